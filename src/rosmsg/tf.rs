//! Rigid transforms and the tf tree: where each frame is, relative to its parent, over time.
//!
//! This is the part of tf2's `BufferCore` a mapper needs, fed one transform at a time, in
//! a bag's order or as they arrive on the wire. Each frame has one parent (the first parent
//! it was published with; samples that would re-parent it are counted and ignored). A link
//! is either static (from `/tf_static`, valid at every time) or a time series of samples
//! (from `/tf` or an Odometry topic), kept sorted by stamp whatever order they come in. A
//! lookup walks from both frames up to their common ancestor and composes the links on the
//! way, each evaluated at the requested time: translation interpolated linearly, rotation
//! by slerp along the shorter arc, between the two samples around that time. A time before
//! a link's first sample or after its last is an error, as in tf2 (no extrapolation): the
//! caller counts such scans as skipped. [`TfTree::readiness`] says, as tf2's message filter
//! asks, whether every dynamic link already has a sample after a time, so that a lookup
//! there can no longer change.
//!
//! Transforms are kept in 3-D until the end and only then projected onto the plane, so a
//! sensor mounted with roll or pitch on a chain of links comes out right, and an
//! upside-down lidar can be recognised (its scan plane normal points down).

pub use crate::transform::{Planar, Transform3};
use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};

/// Why a transform could not be looked up.
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum LookupError {
    /// The frames are not connected, or one is not in the tree.
    NoPath,
    /// The time is before the first sample of the link `parent -> child`.
    BeforeFirst {
        /// The link's parent frame.
        parent: String,
        /// The link's child frame.
        child: String,
    },
    /// The time is after the last sample of the link `parent -> child`.
    AfterLast {
        /// The link's parent frame.
        parent: String,
        /// The link's child frame.
        child: String,
    },
    /// The tf needed did not come within the time a caller was willing to wait.
    TimedOut,
}

/// One frame's link to its parent.
#[derive(Clone, Debug)]
struct Link {
    parent: String,
    static_transform: Option<Transform3>,
    /// `(stamp ns, transform)`, sorted by stamp, one sample per stamp.
    samples: Vec<(i64, Transform3)>,
    /// Samples published for this link (static re-publications included), for `info`.
    published: u64,
    /// Set by [`TfTree::pin_static`]: what the bag or the wire says about this link is
    /// ignored.
    pinned: bool,
}

/// What happened to a transform offered to [`TfTree::add`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Added {
    /// Added.
    Yes,
    /// NaN, infinite or a zero quaternion: ignored.
    Invalid,
    /// The child already has another parent: ignored.
    Conflict,
}

/// A link as [`TfTree::links`] reports it.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkInfo {
    /// The parent frame.
    pub parent: String,
    /// The child frame.
    pub child: String,
    /// Whether the link is static (from `/tf_static` or a mount).
    pub is_static: bool,
    /// Samples published for it.
    pub samples: u64,
    /// Stamps of the first and last sample of a dynamic link.
    pub span: Option<(i64, i64)>,
}

/// How far a lookup at a time can be answered now: tf2's message-filter question.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Readiness {
    /// Every dynamic link on the path has a sample after the time: the lookup is final.
    Ready,
    /// Some dynamic link on the path has no sample after the time yet.
    Wait,
    /// A lookup can never succeed: the time is before the first sample of a link (tf2
    /// keeps no older data either).
    Never(LookupError),
    /// The frames are not connected (yet).
    NoPath,
}

/// The tf tree of a bag or a live stream.
#[derive(Clone, Debug, Default)]
pub struct TfTree {
    links: HashMap<String, Link>,
}

/// tf2 ignores a leading slash (a ROS 1 habit): `/base_link` is `base_link`.
pub fn frame_name(id: &str) -> &str {
    id.strip_prefix('/').unwrap_or(id)
}

impl TfTree {
    /// An empty tree.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one published transform of `child` in `parent` at `stamp` (ns).
    pub fn add(
        &mut self,
        parent: &str,
        child: &str,
        stamp: i64,
        transform: &Transform3,
        is_static: bool,
    ) -> Added {
        let (parent, child) = (frame_name(parent), frame_name(child));
        let Some(t) = transform.normalized() else {
            return Added::Invalid;
        };
        if parent == child {
            return Added::Conflict;
        }
        let link = self.links.entry(child.to_string()).or_insert_with(|| Link {
            parent: parent.to_string(),
            static_transform: None,
            samples: Vec::new(),
            published: 0,
            pinned: false,
        });
        if link.pinned {
            return Added::Yes;
        }
        if link.parent != parent {
            return Added::Conflict;
        }
        link.published += 1;
        if is_static {
            // A static transform re-published later replaces the earlier one (latching).
            link.static_transform = Some(t);
        } else {
            // Kept sorted as samples come; of several with the same stamp the last
            // published wins. Samples nearly always come in order: this is a push.
            let i = link.samples.partition_point(|s| s.0 <= stamp);
            match link.samples.get_mut(i.wrapping_sub(1)) {
                Some(last) if last.0 == stamp => last.1 = t,
                _ => link.samples.insert(i, (stamp, t)),
            }
        }
        Added::Yes
    }

    /// The stamp of the newest sample of `child`'s dynamic link.
    pub fn newest(&self, child: &str) -> Option<i64> {
        self.links
            .get(frame_name(child))?
            .samples
            .last()
            .map(|s| s.0)
    }

    /// The parent `child` is linked to, if any.
    pub fn parent(&self, child: &str) -> Option<&str> {
        self.links.get(frame_name(child)).map(|l| l.parent.as_str())
    }

    /// Forgets `child`'s link to its parent.
    pub fn remove_link(&mut self, child: &str) {
        self.links.remove(frame_name(child));
    }

    /// Forgets every dynamic sample, keeping the static links and which frame is whose
    /// child: what tf2 does when time jumps back.
    pub fn clear_dynamic(&mut self) {
        for link in self.links.values_mut() {
            link.samples.clear();
        }
    }

    /// Drops samples no lookup at `stamp` or later needs: on each link, those before the
    /// last sample at or before `stamp`.
    pub fn forget_before(&mut self, stamp: i64) {
        for link in self.links.values_mut() {
            let i = link.samples.partition_point(|s| s.0 <= stamp);
            if i > 1 {
                link.samples.drain(..i - 1);
            }
        }
    }

    /// Makes `child` a static child of `parent`, replacing whatever link it had, for good:
    /// later [`TfTree::add`]s for `child` are ignored (a mount given on the command line
    /// overrides the bag).
    pub fn pin_static(&mut self, parent: &str, child: &str, transform: &Transform3) {
        let (parent, child) = (frame_name(parent), frame_name(child));
        self.links.insert(
            child.to_string(),
            Link {
                parent: parent.to_string(),
                static_transform: Some(*transform),
                samples: Vec::new(),
                published: 1,
                pinned: true,
            },
        );
    }

    /// Every frame that appears in the tree, as a parent or a child.
    pub fn frames(&self) -> BTreeSet<&str> {
        self.links
            .iter()
            .flat_map(|(c, l)| [c.as_str(), l.parent.as_str()])
            .collect()
    }

    /// Whether `frame` appears in the tree, as a parent or a child.
    pub fn has_frame(&self, frame: &str) -> bool {
        let frame = frame_name(frame);
        self.links.contains_key(frame) || self.links.values().any(|l| l.parent == frame)
    }

    /// `frame` and its ancestors, up to the root. A cycle (possible only in corrupt data)
    /// ends the chain where it closes.
    fn chain<'s>(&'s self, frame: &'s str) -> Vec<&'s str> {
        let mut out = vec![frame];
        let mut seen = HashSet::from([frame]);
        let mut current = frame;
        while let Some(link) = self.links.get(current) {
            if !seen.insert(link.parent.as_str()) {
                break;
            }
            current = &link.parent;
            out.push(current);
        }
        out
    }

    /// The root of the tree `frame` belongs to.
    pub fn root_of<'s>(&'s self, frame: &'s str) -> &'s str {
        self.chain(frame_name(frame))
            .last()
            .copied()
            .unwrap_or(frame)
    }

    /// Whether a lookup between the two frames can succeed at some time.
    pub fn connected(&self, a: &str, b: &str) -> bool {
        let (a, b) = (frame_name(a), frame_name(b));
        if a == b {
            return true;
        }
        if !self.has_frame(a) || !self.has_frame(b) {
            return false;
        }
        let up: HashSet<&str> = self.chain(a).into_iter().collect();
        self.chain(b).iter().any(|f| up.contains(f))
    }

    /// The link of `child` to its parent at `stamp`.
    fn link_at(&self, child: &str, link: &Link, stamp: i64) -> Result<Transform3, LookupError> {
        if let Some(t) = link.static_transform {
            return Ok(t);
        }
        let s = &link.samples;
        let names = || (link.parent.clone(), child.to_string());
        // Index of the first sample after `stamp`.
        let i = s.partition_point(|(t, _)| *t <= stamp);
        if i == 0 {
            let (parent, child) = names();
            return Err(LookupError::BeforeFirst { parent, child });
        }
        let (t0, a) = &s[i - 1];
        if *t0 == stamp {
            return Ok(*a);
        }
        let Some((t1, b)) = s.get(i) else {
            let (parent, child) = names();
            return Err(LookupError::AfterLast { parent, child });
        };
        // In i128: stamps from a corrupt bag may be far apart enough to overflow i64.
        let f = (stamp as i128 - *t0 as i128) as f64 / (*t1 as i128 - *t0 as i128) as f64;
        Ok(Transform3::interpolate(a, b, f))
    }

    /// The frames whose links lead from `source` and from `target` up to their common
    /// ancestor, in that order; `None` when they are not connected.
    fn paths<'s>(&'s self, target: &'s str, source: &'s str) -> Option<[Vec<&'s str>; 2]> {
        let up_source = self.chain(source);
        let up_target = self.chain(target);
        let in_target: HashSet<&str> = up_target.iter().copied().collect();
        let common = *up_source.iter().find(|f| in_target.contains(*f))?;
        // Every frame before `common` in a chain has a link (the chain went on past it).
        let below = |chain: Vec<&'s str>| chain.into_iter().take_while(|f| *f != common).collect();
        Some([below(up_source), below(up_target)])
    }

    /// The pose of `source` in `target` at `stamp` (ns): tf2's
    /// `lookupTransform(target, source, stamp)`.
    pub fn lookup(
        &self,
        target: &str,
        source: &str,
        stamp: i64,
    ) -> Result<Transform3, LookupError> {
        let (target, source) = (frame_name(target), frame_name(source));
        if target == source {
            return Ok(Transform3::IDENTITY);
        }
        let [up_source, up_target] = self.paths(target, source).ok_or(LookupError::NoPath)?;
        // The pose of a path's first frame in the common ancestor.
        let down_to = |path: &[&str]| -> Result<Transform3, LookupError> {
            let mut t = Transform3::IDENTITY;
            for f in path {
                t = self.link_at(f, &self.links[*f], stamp)?.compose(&t);
            }
            Ok(t)
        };
        let common_source = down_to(&up_source)?;
        let common_target = down_to(&up_target)?;
        Ok(common_target.inverse().compose(&common_source))
    }

    /// Whether [`TfTree::lookup`] at `stamp` can be answered for good now: every dynamic
    /// link between the frames has a sample after `stamp`, so no sample still to come can
    /// change the answer (as long as each link's samples come in stamp order).
    pub fn readiness(&self, target: &str, source: &str, stamp: i64) -> Readiness {
        let (target, source) = (frame_name(target), frame_name(source));
        if target == source {
            return Readiness::Ready;
        }
        let Some(paths) = self.paths(target, source) else {
            return Readiness::NoPath;
        };
        let mut ready = Readiness::Ready;
        for f in paths.iter().flatten() {
            let link = &self.links[*f];
            if link.static_transform.is_some() {
                continue;
            }
            match (link.samples.first(), link.samples.last()) {
                (Some(first), _) if first.0 > stamp => {
                    return Readiness::Never(LookupError::BeforeFirst {
                        parent: link.parent.clone(),
                        child: f.to_string(),
                    })
                }
                (Some(_), Some(last)) if last.0 > stamp => {}
                _ => ready = Readiness::Wait,
            }
        }
        ready
    }

    /// Whether `frame`'s chain up to its root has a dynamic link with samples: the robot's
    /// pose source has started, so the root is more than a static mount.
    pub fn moves(&self, frame: &str) -> bool {
        self.chain(frame_name(frame))
            .iter()
            .filter_map(|f| self.links.get(*f))
            .any(|l| l.static_transform.is_none() && !l.samples.is_empty())
    }

    /// Every link, sorted by parent and child.
    pub fn links(&self) -> Vec<LinkInfo> {
        let mut out: Vec<LinkInfo> = self
            .links
            .iter()
            .map(|(child, l)| LinkInfo {
                parent: l.parent.clone(),
                child: child.clone(),
                is_static: l.static_transform.is_some(),
                samples: l.published,
                span: match (l.static_transform, l.samples.first(), l.samples.last()) {
                    (None, Some(a), Some(b)) => Some((a.0, b.0)),
                    _ => None,
                },
            })
            .collect();
        out.sort_by(|a, b| (&a.parent, &a.child).cmp(&(&b.parent, &b.child)));
        out
    }

    /// The children of each frame, for printing the tree.
    pub fn children(&self) -> BTreeMap<&str, Vec<&str>> {
        let mut out: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
        for (child, l) in &self.links {
            out.entry(l.parent.as_str()).or_default().push(child);
        }
        for v in out.values_mut() {
            v.sort_unstable();
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scan::Pose2;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn yaw(theta: f64, x: f64, y: f64) -> Transform3 {
        Transform3::from_pose2(&Pose2::new(x, y, theta))
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    /// The scalar formulas this file used before glam, element by element.
    mod scalar {
        pub fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
            let [x, y, z, w] = q;
            let cross = |a: [f64; 3], b: [f64; 3]| {
                [
                    a[1] * b[2] - a[2] * b[1],
                    a[2] * b[0] - a[0] * b[2],
                    a[0] * b[1] - a[1] * b[0],
                ]
            };
            let u = [x, y, z];
            let t = cross(u, v).map(|c| 2.0 * c);
            let ut = cross(u, t);
            [0, 1, 2].map(|i| v[i] + w * t[i] + ut[i])
        }

        pub fn mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
            let [ax, ay, az, aw] = a;
            let [bx, by, bz, bw] = b;
            [
                aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx,
                aw * bz + ax * by - ay * bx + az * bw,
                aw * bw - ax * bx - ay * by - az * bz,
            ]
        }

        pub fn slerp(qa: [f64; 4], mut qb: [f64; 4], f: f64) -> [f64; 4] {
            let lerp = |x: f64, y: f64| x + (y - x) * f;
            let mut dot: f64 = (0..4).map(|i| qa[i] * qb[i]).sum();
            if dot < 0.0 {
                qb = qb.map(|v| -v);
                dot = -dot;
            }
            if dot > 0.9995 {
                let q = [0, 1, 2, 3].map(|i| lerp(qa[i], qb[i]));
                let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
                q.map(|v| v / n)
            } else {
                let theta = dot.clamp(-1.0, 1.0).acos();
                let s = theta.sin();
                let wa = ((1.0 - f) * theta).sin() / s;
                let wb = (f * theta).sin() / s;
                [0, 1, 2, 3].map(|i| wa * qa[i] + wb * qb[i])
            }
        }
    }

    #[test]
    fn glam_keeps_the_bits_of_the_scalar_formulas() {
        // A deterministic spread of rotations and vectors, near-equal pairs included.
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for k in 0..2000 {
            let mut random = || {
                Transform3 {
                    translation: [next() * 50.0, next() * 50.0, next()],
                    rotation: [next(), next(), next(), next()],
                }
                .normalized()
                .unwrap()
            };
            let (a, mut b) = (random(), random());
            if k % 3 == 0 {
                b.rotation = a.rotation.map(|v| v + 1e-4 * v);
            }
            let f = (k % 7) as f64 / 6.0;
            let v = b.translation;
            let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a.rotate(v)), bits(&scalar::rotate(a.rotation, v)));
            let c = a.compose(&b);
            assert_eq!(
                bits(&c.rotation),
                bits(&scalar::mul(a.rotation, b.rotation))
            );
            let r = scalar::rotate(a.rotation, b.translation);
            let t: Vec<f64> = (0..3).map(|i| a.translation[i] + r[i]).collect();
            assert_eq!(bits(&c.translation), bits(&t));
            let m = Transform3::interpolate(&a, &b, f);
            let q = scalar::slerp(a.rotation, b.rotation, f);
            assert_eq!(bits(&m.rotation), bits(&q), "{k}");
            let t: Vec<f64> = (0..3)
                .map(|i| a.translation[i] + (b.translation[i] - a.translation[i]) * f)
                .collect();
            assert_eq!(bits(&m.translation), bits(&t));
        }
    }

    #[test]
    fn compose_and_inverse_agree_with_pose2() {
        let a = Pose2::new(1.0, 2.0, 0.7);
        let b = Pose2::new(-0.3, 0.4, -1.9);
        let c = Transform3::from_pose2(&a)
            .compose(&Transform3::from_pose2(&b))
            .planar()
            .pose;
        let expect = a.compose(&b);
        assert!(close(c.x, expect.x) && close(c.y, expect.y));
        let d = (c.theta - expect.theta + PI).rem_euclid(2.0 * PI) - PI;
        assert!(close(d, 0.0), "{d}");
        let t = Transform3::from_pose2(&a);
        let id = t.compose(&t.inverse());
        assert!(id.translation.iter().all(|v| v.abs() < 1e-12));
    }

    #[test]
    fn interpolation_takes_the_short_way() {
        // From +170° to -170°: halfway is 180°, not 0°.
        let a = yaw(170f64.to_radians(), 0.0, 0.0);
        let b = yaw(-170f64.to_radians(), 2.0, 0.0);
        let m = Transform3::interpolate(&a, &b, 0.5).planar().pose;
        assert!(close(m.x, 1.0));
        assert!(close(m.theta.abs(), PI), "{}", m.theta);
        let q = Transform3::interpolate(&a, &b, 0.25).planar().pose;
        assert!(close(q.theta, 175f64.to_radians()), "{}", q.theta);
    }

    #[test]
    fn upside_down_is_recognised() {
        // Roll of 180°: z axis points down.
        let t = Transform3 {
            translation: [0.0; 3],
            rotation: [1.0, 0.0, 0.0, 0.0],
        };
        assert!(close(t.planar().up, -1.0));
        assert!(close(yaw(1.0, 0.0, 0.0).planar().up, 1.0));
    }

    #[test]
    fn lookup_through_static_and_dynamic_links() {
        let mut tree = TfTree::new();
        tree.add("odom", "base", 0, &yaw(0.0, 0.0, 0.0), false);
        tree.add("odom", "base", 10, &yaw(FRAC_PI_2, 10.0, 0.0), false);
        tree.add("/base", "laser", 0, &yaw(FRAC_PI_2, 1.0, 0.0), true);
        assert_eq!(
            tree.add("other", "laser", 0, &yaw(0.0, 0.0, 0.0), true),
            Added::Conflict
        );
        let bad = Transform3 {
            translation: [f64::NAN, 0.0, 0.0],
            rotation: [0.0, 0.0, 0.0, 1.0],
        };
        assert_eq!(tree.add("odom", "base", 5, &bad, false), Added::Invalid);
        let p = tree.lookup("odom", "laser", 5).unwrap().planar().pose;
        // Base at (5, 0) facing 45°; laser 1 m ahead of it, facing 135°.
        let h = std::f64::consts::FRAC_PI_4;
        assert!(close(p.x, 5.0 + h.cos()) && close(p.y, h.sin()), "{p:?}");
        assert!(close(p.theta, 3.0 * h));
        // The inverse direction.
        let back = tree.lookup("laser", "odom", 5).unwrap();
        let round = tree.lookup("odom", "laser", 5).unwrap().compose(&back);
        assert!(round.translation.iter().all(|v| v.abs() < 1e-9));
        assert_eq!(
            tree.lookup("odom", "laser", -1),
            Err(LookupError::BeforeFirst {
                parent: "odom".into(),
                child: "base".into()
            })
        );
        assert!(matches!(
            tree.lookup("odom", "laser", 11),
            Err(LookupError::AfterLast { .. })
        ));
        assert_eq!(tree.lookup("odom", "camera", 5), Err(LookupError::NoPath));
        assert!(tree.connected("laser", "odom"));
        assert!(!tree.connected("laser", "map"));
        assert_eq!(tree.root_of("laser"), "odom");
    }

    #[test]
    fn cycles_do_not_hang() {
        let mut tree = TfTree::new();
        tree.add("a", "b", 0, &Transform3::IDENTITY, true);
        tree.add("b", "a", 0, &Transform3::IDENTITY, true);
        let _ = tree.lookup("a", "c", 0);
        let _ = tree.root_of("a");
        assert!(tree.connected("a", "b"));
    }
}
