// The Fast DDS peer of tests/it/ros.rs, a stock eProsima Fast DDS participant (Debian's
// libfastrtps, the pinned loopback profile loopback.xml and default QoS otherwise).
//
//   fastdds_peer replay --domain N --profile XML --messages FILE [--settle S] [--timeout S]
//     publishes the records of FILE (a byte naming the topic, 0 /tf_static, 1 /tf,
//     2 /scan, a little-endian u32 length, then the message's CDR bytes as a bag stores
//     them) once conegrid's readers matched, reliable, as the Cyclone peer does; then
//     waits until rt/map has had no new stamp for S seconds.
//   fastdds_peer join --domain N --profile XML --out PREFIX --reliability R [--listen S]
//     a late joiner: a transient-local keep-last-1 reader of rt/map, reliable or
//     best_effort, that listens S seconds after its first grid and writes PREFIX.json
//     (how many grids came, the seconds from the match to the first, the first grid's
//     metadata, Fast DDS's sample-lost count) and PREFIX.bin (the first grid's cells).
#include "ros_typesPubSubTypes.h"

#include <fastdds/dds/domain/DomainParticipant.hpp>
#include <fastdds/dds/domain/DomainParticipantFactory.hpp>
#include <fastdds/dds/publisher/DataWriter.hpp>
#include <fastdds/dds/publisher/Publisher.hpp>
#include <fastdds/dds/subscriber/DataReader.hpp>
#include <fastdds/dds/subscriber/SampleInfo.hpp>
#include <fastdds/dds/subscriber/Subscriber.hpp>
#include <fastdds/dds/topic/TypeSupport.hpp>

#include <chrono>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <iostream>
#include <map>
#include <string>
#include <thread>
#include <vector>

using namespace eprosima::fastdds::dds;
using Clock = std::chrono::steady_clock;
using Grid = nav_msgs::msg::dds_::OccupancyGrid_;

namespace {

std::map<std::string, std::string> parse_flags(int argc, char** argv) {
  std::map<std::string, std::string> flags;
  for (int i = 2; i + 1 < argc; i += 2) flags[argv[i]] = argv[i + 1];
  return flags;
}

std::string need(std::map<std::string, std::string>& flags, const std::string& name) {
  auto it = flags.find(name);
  if (it == flags.end()) {
    std::cerr << "fastdds_peer: " << name << " is required\n";
    std::exit(2);
  }
  return it->second;
}

double seconds_since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

DomainParticipant* participant_on(int domain, const std::string& profile) {
  auto* factory = DomainParticipantFactory::get_instance();
  if (factory->load_XML_profiles_file(profile) != ReturnCode_t::RETCODE_OK) {
    std::cerr << "fastdds_peer: cannot load " << profile << "\n";
    std::exit(2);
  }
  auto* p = factory->create_participant_with_profile(domain, "conegrid_loopback");
  if (p == nullptr) {
    std::cerr << "fastdds_peer: no participant\n";
    std::exit(2);
  }
  return p;
}

DataWriterQos writer_qos(bool transient_local, int32_t depth) {
  DataWriterQos q = DATAWRITER_QOS_DEFAULT;
  q.reliability().kind = RELIABLE_RELIABILITY_QOS;
  q.durability().kind = transient_local ? TRANSIENT_LOCAL_DURABILITY_QOS : VOLATILE_DURABILITY_QOS;
  q.history().kind = KEEP_LAST_HISTORY_QOS;
  q.history().depth = depth;
  return q;
}

DataReaderQos map_reader_qos(bool reliable) {
  DataReaderQos q = DATAREADER_QOS_DEFAULT;
  q.reliability().kind = reliable ? RELIABLE_RELIABILITY_QOS : BEST_EFFORT_RELIABILITY_QOS;
  q.durability().kind = TRANSIENT_LOCAL_DURABILITY_QOS;
  q.history().kind = KEEP_LAST_HISTORY_QOS;
  q.history().depth = 1;
  return q;
}

struct Writer {
  TypeSupport type;
  DataWriter* writer;
};

Writer make_writer(DomainParticipant* p, Publisher* pub, TopicDataType* t, const char* topic,
                   bool transient_local, int32_t depth) {
  TypeSupport type(t);
  type.register_type(p);
  Topic* tp = p->create_topic(topic, type.get_type_name(), TOPIC_QOS_DEFAULT);
  return {type, pub->create_datawriter(tp, writer_qos(transient_local, depth))};
}

int replay(std::map<std::string, std::string>& flags) {
  auto started = Clock::now();
  int domain = std::stoi(need(flags, "--domain"));
  double settle = flags.count("--settle") ? std::stod(flags["--settle"]) : 2.0;
  double timeout = flags.count("--timeout") ? std::stod(flags["--timeout"]) : 120.0;
  std::ifstream in(need(flags, "--messages"), std::ios::binary);
  std::vector<std::pair<int, std::vector<char>>> records;
  uint8_t topic;
  while (in.read(reinterpret_cast<char*>(&topic), 1)) {
    uint8_t len_bytes[4];
    in.read(reinterpret_cast<char*>(len_bytes), 4);
    uint32_t len = len_bytes[0] | len_bytes[1] << 8 | len_bytes[2] << 16 | uint32_t(len_bytes[3]) << 24;
    std::vector<char> bytes(len);
    in.read(bytes.data(), len);
    if (!in || topic > 2) {
      std::cerr << "fastdds_peer: a truncated or unknown record\n";
      return 2;
    }
    records.emplace_back(topic, std::move(bytes));
  }

  auto* p = participant_on(domain, need(flags, "--profile"));
  auto* pub = p->create_publisher(PUBLISHER_QOS_DEFAULT);
  std::vector<Writer> writers;
  writers.push_back(make_writer(p, pub, new tf2_msgs::msg::dds_::TFMessage_PubSubType(), "rt/tf_static", true, 100));
  writers.push_back(make_writer(p, pub, new tf2_msgs::msg::dds_::TFMessage_PubSubType(), "rt/tf", false, 100));
  writers.push_back(make_writer(p, pub, new sensor_msgs::msg::dds_::LaserScan_PubSubType(), "rt/scan", false, 1000));
  TypeSupport grid_type(new nav_msgs::msg::dds_::OccupancyGrid_PubSubType());
  grid_type.register_type(p);
  Topic* map_topic = p->create_topic("rt/map", grid_type.get_type_name(), TOPIC_QOS_DEFAULT);
  auto* sub = p->create_subscriber(SUBSCRIBER_QOS_DEFAULT);
  DataReader* map_reader = sub->create_datareader(map_topic, map_reader_qos(true));

  // Wait for conegrid's readers before replaying, so nothing is published to no one.
  for (;;) {
    bool all = true;
    for (auto& w : writers) {
      PublicationMatchedStatus s;
      w.writer->get_publication_matched_status(s);
      all = all && s.current_count > 0;
    }
    if (all) break;
    if (seconds_since(started) > timeout) {
      std::cerr << "fastdds_peer: conegrid's subscriptions never matched\n";
      return 1;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }

  tf2_msgs::msg::dds_::TFMessage_ tf;
  sensor_msgs::msg::dds_::LaserScan_ scan;
  for (auto& r : records) {
    eprosima::fastrtps::rtps::SerializedPayload_t payload(static_cast<uint32_t>(r.second.size()));
    std::memcpy(payload.data, r.second.data(), r.second.size());
    payload.length = static_cast<uint32_t>(r.second.size());
    void* msg = r.first == 2 ? static_cast<void*>(&scan) : static_cast<void*>(&tf);
    Writer& w = writers[r.first];
    if (!w.type.deserialize(&payload, msg) || !w.writer->write(msg)) {
      std::cerr << "fastdds_peer: a message of topic " << r.first << " did not go out\n";
      return 1;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }

  // The node publishes a whole grid once the publish period is up after the last scan.
  Grid grid;
  SampleInfo info;
  auto last_new = Clock::now();
  int32_t last_sec = -1;
  uint32_t last_nanosec = 0;
  while (last_sec < 0 || seconds_since(last_new) < settle) {
    if (seconds_since(started) > timeout) {
      std::cerr << "fastdds_peer: no map after the replay\n";
      return 1;
    }
    map_reader->wait_for_unread_message(eprosima::fastrtps::Duration_t(0, 20000000));
    while (map_reader->take_next_sample(&grid, &info) == ReturnCode_t::RETCODE_OK) {
      if (!info.valid_data) continue;
      auto& st = grid.header().stamp();
      if (st.sec() != last_sec || st.nanosec() != last_nanosec) {
        last_sec = st.sec();
        last_nanosec = st.nanosec();
        last_new = Clock::now();
      }
    }
  }
  std::cerr << "fastdds_peer: replayed " << records.size() << " messages\n";
  p->delete_contained_entities();
  DomainParticipantFactory::get_instance()->delete_participant(p);
  return 0;
}

int join(std::map<std::string, std::string>& flags) {
  auto started = Clock::now();
  int domain = std::stoi(need(flags, "--domain"));
  std::string out = need(flags, "--out");
  std::string reliability = need(flags, "--reliability");
  if (reliability != "reliable" && reliability != "best_effort") {
    std::cerr << "fastdds_peer: --reliability is reliable or best_effort\n";
    return 2;
  }
  double listen = flags.count("--listen") ? std::stod(flags["--listen"]) : 3.0;
  double timeout = flags.count("--timeout") ? std::stod(flags["--timeout"]) : 60.0;

  auto* p = participant_on(domain, need(flags, "--profile"));
  TypeSupport type(new nav_msgs::msg::dds_::OccupancyGrid_PubSubType());
  type.register_type(p);
  Topic* topic = p->create_topic("rt/map", type.get_type_name(), TOPIC_QOS_DEFAULT);
  auto* sub = p->create_subscriber(SUBSCRIBER_QOS_DEFAULT);
  DataReader* reader = sub->create_datareader(topic, map_reader_qos(reliability == "reliable"));
  if (reader == nullptr) {
    std::cerr << "fastdds_peer: no reader with these QoS\n";
    return 2;
  }

  Grid first, grid;
  SampleInfo info;
  int samples = 0;
  double matched_at = -1, first_at = -1;
  Clock::time_point first_time;
  while (samples == 0 || seconds_since(first_time) < listen) {
    if (samples == 0 && seconds_since(started) > timeout) break;
    if (matched_at < 0) {
      SubscriptionMatchedStatus s;
      reader->get_subscription_matched_status(s);
      if (s.current_count > 0) matched_at = seconds_since(started);
    }
    reader->wait_for_unread_message(eprosima::fastrtps::Duration_t(0, 1000000));
    while (reader->take_next_sample(&grid, &info) == ReturnCode_t::RETCODE_OK) {
      if (!info.valid_data) continue;
      if (samples == 0) {
        first_time = Clock::now();
        first_at = seconds_since(started);
        first = grid;
      }
      samples += 1;
    }
  }
  SampleLostStatus lost;
  reader->get_sample_lost_status(lost);

  std::ofstream json(out + ".json");
  auto& i = first.info();
  json.precision(17);
  json << "{\"samples\": " << samples << ", \"matched_s\": " << matched_at
       << ", \"first_sample_s\": " << first_at
       << ", \"match_to_first_s\": " << (first_at >= 0 && matched_at >= 0 ? first_at - matched_at : -1)
       << ", \"sample_lost\": " << lost.total_count << ", \"frame_id\": \"" << first.header().frame_id()
       << "\", \"stamp\": [" << first.header().stamp().sec() << ", " << first.header().stamp().nanosec()
       << "], \"resolution\": " << i.resolution() << ", \"width\": " << i.width()
       << ", \"height\": " << i.height() << ", \"origin\": [" << i.origin().position().x() << ", "
       << i.origin().position().y() << "]}\n";
  std::ofstream bin(out + ".bin", std::ios::binary);
  bin.write(reinterpret_cast<const char*>(first.data().data()), first.data().size());
  p->delete_contained_entities();
  DomainParticipantFactory::get_instance()->delete_participant(p);
  if (samples == 0) {
    std::cerr << "fastdds_peer: no grid on rt/map\n";
    return 1;
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  std::string mode = argc > 1 ? argv[1] : "";
  auto flags = parse_flags(argc, argv);
  if (mode == "replay") return replay(flags);
  if (mode == "join") return join(flags);
  std::cerr << "usage: fastdds_peer replay|join --domain N --profile XML ...\n";
  return 2;
}
