"""Map a log from Python and look at the map with numpy (docs/python.md runs this)."""

import sys

import numpy as np

import conegrid

log = sys.argv[1] if len(sys.argv) > 1 else "data/intel-corrected.log.gz"
mapper = conegrid.Mapper(sensor="lidar", resolution=0.05, backend="cpu")
for scan in conegrid.read_log(log):  # or mapper.insert_log(log) in one call
    mapper.insert_scan(**scan)

cells = mapper.log_odds()  # int32, conegrid.UNKNOWN where never observed
p = mapper.probability()  # float32, NaN where never observed
known = cells != conegrid.UNKNOWN
print(f"{mapper.stats()['scans']} scans, {cells.shape[1]} x {cells.shape[0]} cells "
      f"at {mapper.resolution} m, origin {mapper.origin}")
print(f"{known.sum()} known cells, {(p[known] > 0.5).sum()} occupied")
assert np.isnan(p[~known]).all()
