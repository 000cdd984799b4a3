//! Exact ray casting and cone queries on hand-made worlds with known answers.

#![cfg(feature = "sim")]

use conegrid::mapfile::CellClass;
use conegrid::sim::geom::{Cone, Segment, Vec2};
use conegrid::sim::mapserver::ClassGrid;
use conegrid::sim::world::{GridWorld, VectorWorld, World};

const EPS: f64 = 1e-12;

fn room() -> World {
    // A 4 m x 3 m room with a pillar at (2, 2.5), radius 0.3.
    World::Vector(
        VectorWorld::from_toml_str(
            "[bounds]\nmin = [0, 0]\nmax = [4, 3]\n[[circle]]\ncenter = [2.0, 2.5]\nradius = 0.3\n",
            "room",
        )
        .unwrap(),
    )
}

fn dist(w: &World, o: (f64, f64), deg: f64) -> Option<f64> {
    w.cast_ray(
        Vec2::new(o.0, o.1),
        Vec2::from_angle(deg.to_radians()),
        100.0,
    )
    .map(|h| h.dist)
}

#[test]
fn box_walls_at_known_distances() {
    let w = room();
    assert!((dist(&w, (1.0, 1.0), 0.0).unwrap() - 3.0).abs() < EPS);
    assert!((dist(&w, (1.0, 1.0), 90.0).unwrap() - 2.0).abs() < EPS);
    assert!((dist(&w, (1.0, 1.0), 180.0).unwrap() - 1.0).abs() < EPS);
    assert!((dist(&w, (1.0, 1.0), -90.0).unwrap() - 1.0).abs() < EPS);
    // Exactly into the corner (4, 3): both walls meet there; the corner is a hit.
    let d = Vec2::new(3.0, 2.0);
    let h = w
        .cast_ray(Vec2::new(1.0, 1.0), d.unit().unwrap(), 100.0)
        .unwrap();
    assert!((h.dist - 13f64.sqrt()).abs() < 1e-12, "{h:?}");
    // Max range cuts returns off.
    assert!(w
        .cast_ray(Vec2::new(1.0, 1.0), Vec2::new(1.0, 0.0), 2.999)
        .is_none());
}

#[test]
fn circle_head_on_and_tangent() {
    let w = room();
    // Head on from the left: 2 - 0.3 - 0.5 = 1.2 m.
    assert!((dist(&w, (0.5, 2.5), 0.0).unwrap() - 1.2).abs() < EPS);
    // Tangent: along y = 2.8 the ray grazes the top of the pillar at (2, 2.8).
    let h = World::cast_ray(&w, Vec2::new(0.5, 2.8), Vec2::new(1.0, 0.0), 100.0).unwrap();
    assert!((h.dist - 1.5).abs() < 1e-7, "{h:?}");
    assert!((h.point.x - 2.0).abs() < 1e-7);
    // Just above the tangent: misses the pillar, hits the east wall.
    assert!((dist(&w, (0.5, 2.8 + 1e-9), 0.0).unwrap() - 3.5).abs() < EPS);
    // Normal faces the ray and the incidence is 0 head on.
    let h = w
        .cast_ray(Vec2::new(0.5, 2.5), Vec2::new(1.0, 0.0), 100.0)
        .unwrap();
    assert!((h.normal.x + 1.0).abs() < EPS && h.incidence(Vec2::new(0.5, 2.5)) < 1e-9);
}

#[test]
fn grazing_segments() {
    // A ray collinear with a wall meets its near end.
    let s = Segment::new(Vec2::new(2.0, 0.0), Vec2::new(3.0, 0.0));
    let h = s.ray(Vec2::new(0.0, 0.0), Vec2::new(1.0, 0.0)).unwrap();
    assert_eq!(h.dist, 2.0);
    assert!(s.ray(Vec2::new(4.0, 0.0), Vec2::new(1.0, 0.0)).is_none());
    // Through the end point exactly: a hit; a hair beside it: a miss.
    let t = Segment::new(Vec2::new(2.0, 1.0), Vec2::new(2.0, 2.0));
    assert_eq!(
        t.ray(Vec2::new(0.0, 1.0), Vec2::new(1.0, 0.0))
            .unwrap()
            .dist,
        2.0
    );
    assert!(t
        .ray(Vec2::new(0.0, 1.0 - 1e-12), Vec2::new(1.0, 0.0))
        .is_none());
    // Behind the origin: no hit.
    assert!(t.ray(Vec2::new(3.0, 1.5), Vec2::new(1.0, 0.0)).is_none());
}

#[test]
fn cone_nearest_point_is_not_the_axis() {
    // A wall along x = 2.
    let w = World::Vector(VectorWorld {
        segments: vec![Segment::new(Vec2::new(2.0, -5.0), Vec2::new(2.0, 5.0))],
        ..Default::default()
    });
    let o = Vec2::new(0.0, 0.0);
    let half = 25f64.to_radians();
    // Axis at 0: the perpendicular foot is in the cone: 2 m.
    let h = w.nearest_in_cone(&Cone::new(o, 0.0, half), 10.0).unwrap();
    assert!((h.dist - 2.0).abs() < EPS);
    // Axis at 30°: the window is [5°, 55°]; the nearest point is on the 5° edge.
    let h = w
        .nearest_in_cone(&Cone::new(o, 30f64.to_radians(), half), 10.0)
        .unwrap();
    assert!(
        (h.dist - 2.0 / 5f64.to_radians().cos()).abs() < 1e-12,
        "{h:?}"
    );
    // The axis alone would say 2 / cos 30° = 2.309 m.
    assert!(h.dist < 2.0 / 30f64.to_radians().cos() - 0.2);
    // Facing away: nothing.
    assert!(w
        .nearest_in_cone(&Cone::new(o, 180f64.to_radians(), half), 10.0)
        .is_none());
    // Out of range.
    assert!(w.nearest_in_cone(&Cone::new(o, 0.0, half), 1.99).is_none());
}

#[test]
fn cone_nearest_point_of_a_circle() {
    let c = conegrid::sim::geom::Circle {
        center: Vec2::new(3.0, 0.0),
        radius: 0.5,
    };
    let w = World::Vector(VectorWorld {
        circles: vec![c],
        ..Default::default()
    });
    let o = Vec2::new(0.0, 0.0);
    // Centre inside the window: |c| - r.
    let h = w
        .nearest_in_cone(&Cone::new(o, 5f64.to_radians(), 10f64.to_radians()), 10.0)
        .unwrap();
    assert!((h.dist - 2.5).abs() < EPS);
    // Window [5°, 25°]: the centre direction (0°) is outside; the nearest point is where
    // the 5° edge meets the circle: t = 3 cos 5° - sqrt(0.25 - 9 sin² 5°).
    let a = 5f64.to_radians();
    let want = 3.0 * a.cos() - (0.25 - 9.0 * a.sin().powi(2)).sqrt();
    let h = w
        .nearest_in_cone(&Cone::new(o, 15f64.to_radians(), 10f64.to_radians()), 10.0)
        .unwrap();
    assert!((h.dist - want).abs() < 1e-12, "{} vs {want}", h.dist);
    // Window [20°, 40°] misses the circle (it subtends ±9.6°).
    assert!(w
        .nearest_in_cone(&Cone::new(o, 30f64.to_radians(), 10f64.to_radians()), 10.0)
        .is_none());
}

/// A 0.1 m grid, 40 x 30 pixels, free, with the given occupied pixels.
fn grid(occupied: &[(usize, usize)]) -> GridWorld {
    let mut g = ClassGrid::new(0.1, (0.0, 0.0), 40, 30, CellClass::Free);
    for &(i, j) in occupied {
        g.set(i, j, CellClass::Occupied);
    }
    GridWorld::from_grid(g, "grid")
}

#[test]
fn image_world_ray_stops_at_the_pixel_boundary() {
    // A wall of pixels in column 20: x in [2.0, 2.1].
    let col: Vec<(usize, usize)> = (0..30).map(|j| (20, j)).collect();
    let g = grid(&col);
    let w = World::Grid(g.clone());
    let h = w
        .cast_ray(Vec2::new(0.55, 0.55), Vec2::new(1.0, 0.0), 100.0)
        .unwrap();
    assert!((h.dist - 1.45).abs() < 1e-12, "{h:?}");
    // From the other side the boundary is x = 2.1.
    let h = w
        .cast_ray(Vec2::new(3.05, 1.0), Vec2::new(-1.0, 0.0), 100.0)
        .unwrap();
    assert!((h.dist - 0.95).abs() < 1e-12, "{h:?}");
    // Oblique: the exact intersection with the square.
    let d = Vec2::from_angle(30f64.to_radians());
    let h = w.cast_ray(Vec2::new(0.5, 0.5), d, 100.0).unwrap();
    assert!((h.dist - 1.5 / 30f64.to_radians().cos()).abs() < 1e-12);
    // Away from the wall the ray leaves the image: no return.
    assert!(w
        .cast_ray(Vec2::new(0.5, 0.5), Vec2::new(-1.0, 0.0), 100.0)
        .is_none());
}

#[test]
fn image_world_corner_and_edge_touches() {
    let g = grid(&[(5, 5)]); // the square [0.5, 0.6]²
    let w = World::Grid(g);
    // Through the pixel's lower-left corner exactly.
    let h = w
        .cast_ray(
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 1.0).unit().unwrap(),
            100.0,
        )
        .unwrap();
    assert!((h.dist - 0.5 * 2f64.sqrt()).abs() < 1e-9, "{h:?}");
    // Along the pixel's bottom edge: touches it at (0.5, 0.5).
    let h = w
        .cast_ray(Vec2::new(0.05, 0.5), Vec2::new(1.0, 0.0), 100.0)
        .unwrap();
    assert!((h.dist - 0.45).abs() < 1e-12, "{h:?}");
    // A hair below the edge: misses.
    assert!(w
        .cast_ray(Vec2::new(0.05, 0.5 - 1e-9), Vec2::new(1.0, 0.0), 100.0)
        .is_none());
    // Along the top edge, from the right, going left.
    let h = w
        .cast_ray(Vec2::new(1.5, 0.6), Vec2::new(-1.0, 0.0), 100.0)
        .unwrap();
    assert!((h.dist - 0.9).abs() < 1e-12, "{h:?}");
}

#[test]
fn image_world_traversal_agrees_with_its_boundary_segments() {
    // Random pixels, random rays: the grid walk and an analytic cast against the
    // occupied region's boundary segments must give the same distance.
    let mut s = 0x1234_5678_u64;
    let mut rnd = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut occ = Vec::new();
    for _ in 0..60 {
        occ.push(((rnd() * 40.0) as usize, (rnd() * 30.0) as usize));
    }
    let g = grid(&occ);
    let segs = g.boundary().to_vec();
    let w = World::Grid(g);
    let mut hits = 0;
    for _ in 0..3000 {
        let o = Vec2::new(rnd() * 4.0, rnd() * 3.0);
        let i = (o.x / 0.1) as usize;
        let j = (o.y / 0.1) as usize;
        if occ.contains(&(i, j)) {
            continue;
        }
        let d = Vec2::from_angle(rnd() * std::f64::consts::TAU);
        let a = w.cast_ray(o, d, 100.0).map(|h| h.dist);
        let b = segs
            .iter()
            .filter_map(|s| s.ray(o, d))
            .map(|h| h.dist)
            .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.min(x))));
        match (a, b) {
            (Some(a), Some(b)) => {
                assert!(
                    (a - b).abs() < 1e-9,
                    "{o:?} {d:?}: grid {a} vs segments {b}"
                );
                hits += 1;
            }
            (None, None) => {}
            other => panic!("{o:?} {d:?}: {other:?}"),
        }
    }
    assert!(hits > 1000, "{hits}");
}

#[test]
fn image_world_cone_is_exact() {
    // One occupied pixel [2.0, 2.1] x [1.0, 1.1], apex at the origin.
    let w = World::Grid(grid(&[(20, 10)]));
    let o = Vec2::new(0.0, 0.0);
    // A wide cone over it: the nearest point is the pixel's lower-left corner.
    let h = w.nearest_in_cone(&Cone::new(o, 0.5, 0.4), 10.0).unwrap();
    assert!((h.dist - 5f64.sqrt()).abs() < 1e-12, "{h:?}");
    // A narrow cone whose window only clips the pixel's top-left part: the nearest point
    // is on the left face where the lower edge ray crosses it.
    let lo = (1.05f64).atan2(2.0);
    let h = w
        .nearest_in_cone(&Cone::new(o, lo + 0.01, 0.01), 10.0)
        .unwrap();
    assert!((h.dist - 2.0 / lo.cos()).abs() < 1e-12, "{h:?}");
}
