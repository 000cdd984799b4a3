//! The projection of a cloud's points onto 2-D rays: the one float step of the cloud path
//! (see the module doc of [`crate::cloud`] for the model).

use super::{Cloud, CloudModel, GroundGrid, OutsideBand};
use crate::error::{Error, Result};
use crate::transform::Transform3;

/// One 2-D ray of a cloud in map-frame metres, before quantization: free cells from
/// `from`'s cell up to `to`'s, which is occupied for a hit and untouched otherwise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    /// Where the walk starts (the sensor, or where a ray enters the band).
    pub from: [f64; 2],
    /// Where it ends.
    pub to: [f64; 2],
    /// Whether `to`'s cell is marked occupied.
    pub hit: bool,
}

/// What happened to a cloud's points.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PointStats {
    /// Points read, including those dropped.
    pub points: u64,
    /// Points with a NaN or infinite coordinate (dropped).
    pub non_finite: u64,
    /// Points nearer than the minimum range (dropped).
    pub too_near: u64,
    /// Points in the height band that marked their cell.
    pub marked: u64,
    /// Points in the height band beyond the mark range (clear only).
    pub beyond_mark_range: u64,
    /// Points below the band.
    pub below_band: u64,
    /// Points above the band.
    pub above_band: u64,
    /// Points whose height could not be measured from the ground (no ground estimate
    /// under them; dropped).
    pub no_ground: u64,
}

impl PointStats {
    /// Adds another cloud's counts.
    pub fn add(&mut self, o: &PointStats) {
        self.points += o.points;
        self.non_finite += o.non_finite;
        self.too_near += o.too_near;
        self.marked += o.marked;
        self.beyond_mark_range += o.beyond_mark_range;
        self.below_band += o.below_band;
        self.above_band += o.above_band;
        self.no_ground += o.no_ground;
    }
}

/// Appends the 2-D rays of `cloud` under `model` to `out`, in point order. Errors: a pose
/// that is not a finite rigid transform.
pub fn project(
    cloud: &Cloud,
    model: &CloudModel,
    out: &mut Vec<Segment>,
    stats: &mut PointStats,
) -> Result<()> {
    let pose = cloud
        .pose
        .normalized()
        .ok_or_else(|| Error::BadScan(format!("cloud pose {:?} is not finite", cloud.pose)))?;
    let to_band = match &cloud.band_frame {
        Some(b) => Some(
            b.normalized()
                .ok_or_else(|| Error::BadScan(format!("band frame pose {b:?} is not finite")))?
                .inverse(),
        ),
        None => None,
    };
    let band_of = |p: [f64; 3]| to_band.as_ref().map_or(p, |t: &Transform3| t.apply(p));
    stats.points += cloud.points.len() as u64;
    // Each kept point in the map frame, its height above the band frame's z = 0 and its
    // 3-D range; the band-frame points feed the ground estimate.
    let mut kept: Vec<([f64; 3], f64)> = Vec::with_capacity(cloud.points.len());
    let mut in_band_frame: Vec<[f64; 3]> = Vec::new();
    for p in &cloud.points {
        let p = [p[0] as f64, p[1] as f64, p[2] as f64];
        if !p.iter().all(|v| v.is_finite()) {
            stats.non_finite += 1;
            continue;
        }
        let range = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        if range < model.min_range || range == 0.0 {
            stats.too_near += 1;
            continue;
        }
        let w = pose.apply(p);
        let b = band_of(w);
        kept.push((w, range));
        in_band_frame.push(b);
    }
    let origin = pose.translation;
    let origin_b = band_of(origin);
    let ground = model
        .ground
        .as_ref()
        .map(|g| GroundGrid::build(g, origin_b[0], origin_b[1], &in_band_frame));
    let height = |b: [f64; 3]| -> Option<f64> {
        match &ground {
            Some(g) => g.height_at(b[0], b[1]).map(|z| b[2] - z),
            None => Some(b[2]),
        }
    };
    let (lo, hi) = (model.band.min, model.band.max);
    // The sensor's own height, for the rays of points outside the band.
    let origin_h = height(origin_b);
    for (&(w, range), &b) in kept.iter().zip(&in_band_frame) {
        let Some(h) = height(b) else {
            stats.no_ground += 1;
            continue;
        };
        let (dx, dy) = (w[0] - origin[0], w[1] - origin[1]);
        let planar = (dx * dx + dy * dy).sqrt();
        // The point a fraction `t` of the way along the ray, in 2-D.
        let at = |t: f64| [origin[0] + t * dx, origin[1] + t * dy];
        let cut = if planar > model.clear_range {
            model.clear_range / planar
        } else {
            1.0
        };
        if (lo..=hi).contains(&h) {
            if range <= model.mark_range {
                stats.marked += 1;
                if cut < 1.0 {
                    out.push(Segment {
                        from: at(0.0),
                        to: at(cut),
                        hit: false,
                    });
                    out.push(Segment {
                        from: at(1.0),
                        to: at(1.0),
                        hit: true,
                    });
                } else {
                    out.push(Segment {
                        from: at(0.0),
                        to: at(1.0),
                        hit: true,
                    });
                }
            } else {
                stats.beyond_mark_range += 1;
                out.push(Segment {
                    from: at(0.0),
                    to: at(cut),
                    hit: false,
                });
            }
            continue;
        }
        if h < lo {
            stats.below_band += 1;
        } else {
            stats.above_band += 1;
        }
        if model.outside_band != OutsideBand::ClearInBand {
            continue;
        }
        let Some(h0) = origin_h else { continue };
        // Heights along the ray are linear in t (the ground under the ends interpolated):
        // the band holds between the two crossings.
        let (ta, tb) = if h == h0 {
            continue;
        } else {
            ((lo - h0) / (h - h0), (hi - h0) / (h - h0))
        };
        let (t0, t1) = (ta.min(tb).max(0.0), ta.max(tb).min(cut));
        if t0 < t1 {
            out.push(Segment {
                from: at(t0),
                to: at(t1),
                hit: false,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::HeightBand;

    fn cloud(points: Vec<[f32; 3]>) -> Cloud {
        Cloud {
            pose: Transform3 {
                translation: [1.0, 2.0, 1.5],
                rotation: [0.0, 0.0, 0.0, 1.0],
            },
            band_frame: None,
            points,
            time: None,
        }
    }

    fn run(c: &Cloud, m: &CloudModel) -> (Vec<Segment>, PointStats) {
        let (mut out, mut st) = (vec![], PointStats::default());
        project(c, m, &mut out, &mut st).unwrap();
        (out, st)
    }

    #[test]
    fn in_band_points_mark_and_clear_and_the_rest_is_counted() {
        let m = CloudModel::plain(HeightBand { min: 0.2, max: 2.0 });
        let c = cloud(vec![
            [3.0, 0.0, 0.0],      // z 1.5: in band
            [3.0, 0.0, -1.45],    // z 0.05: below
            [3.0, 0.0, 2.0],      // z 3.5: above
            [0.1, 0.0, 0.0],      // nearer than min range
            [f32::NAN, 0.0, 0.0], // not finite
            [50.0, 0.0, 0.0],     // beyond the mark range: clear only, cut at 40 m
        ]);
        let (segs, st) = run(&c, &m);
        assert_eq!(
            segs,
            vec![
                Segment {
                    from: [1.0, 2.0],
                    to: [4.0, 2.0],
                    hit: true
                },
                Segment {
                    from: [1.0, 2.0],
                    to: [41.0, 2.0],
                    hit: false
                },
            ]
        );
        assert_eq!(
            (
                st.points,
                st.marked,
                st.below_band,
                st.above_band,
                st.too_near,
                st.non_finite,
                st.beyond_mark_range
            ),
            (6, 1, 1, 1, 1, 1, 1)
        );
    }

    #[test]
    fn a_hit_beyond_the_clear_range_marks_its_cell_alone() {
        let mut m = CloudModel::plain(HeightBand { min: 0.2, max: 2.0 });
        m.clear_range = 2.0;
        let (segs, _) = run(&cloud(vec![[4.0, 0.0, 0.0]]), &m);
        assert_eq!(
            segs,
            vec![
                Segment {
                    from: [1.0, 2.0],
                    to: [3.0, 2.0],
                    hit: false
                },
                Segment {
                    from: [5.0, 2.0],
                    to: [5.0, 2.0],
                    hit: true
                },
            ]
        );
    }

    #[test]
    fn outside_rays_clear_only_their_part_inside_the_band() {
        let mut m = CloudModel::plain(HeightBand { min: 0.5, max: 2.0 });
        m.outside_band = OutsideBand::ClearInBand;
        // Sensor at z 1.5; a floor point 4 m ahead at z 0: the band holds until z 0.5,
        // two thirds of the way.
        let (segs, st) = run(&cloud(vec![[4.0, 0.0, -1.5]]), &m);
        assert_eq!(st.below_band, 1);
        assert_eq!(segs.len(), 1);
        assert_eq!(segs[0].from, [1.0, 2.0]);
        assert!((segs[0].to[0] - (1.0 + 4.0 * 2.0 / 3.0)).abs() < 1e-12);
        assert!(!segs[0].hit);
        // A ceiling point straight up clears nothing beyond the sensor's own cell's line.
        let (segs, _) = run(&cloud(vec![[2.0, 0.0, 3.0]]), &m);
        assert_eq!(segs.len(), 1);
        assert!((segs[0].to[0] - (1.0 + 2.0 * (0.5 / 3.0))).abs() < 1e-12);
    }

    #[test]
    fn the_band_is_measured_in_the_band_frame() {
        // Sensor pitched down 90° about y: its x axis points down the map's -z.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let mut c = cloud(vec![[1.0, 0.0, 0.0]]);
        c.pose.rotation = [0.0, s, 0.0, s];
        c.band_frame = Some(Transform3 {
            translation: [0.0, 0.0, 0.0],
            rotation: [0.0, 0.0, 0.0, 1.0],
        });
        let m = CloudModel::plain(HeightBand { min: 0.4, max: 0.6 });
        let (segs, st) = run(&c, &m);
        assert_eq!(st.marked, 1, "{st:?}");
        assert!(segs[0].hit);
    }
}
