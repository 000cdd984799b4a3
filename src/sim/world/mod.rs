//! Worlds the simulator casts beams into: a small vector description (walls, boxes,
//! circles) read from TOML ([`vector`]), or an occupancy image, a ROS map_server map
//! ([`grid`]). This module holds what they share: the [`World`] both are, which answers
//! every query by asking the one it holds, and [`Aabb`], the extent of either.
//!
//! Both answer the same three questions, exactly:
//!
//! - [`World::cast_ray`]: where a thin ray first meets a surface. Vector worlds intersect
//!   the ray with every segment and circle analytically. Image worlds walk the pixel grid
//!   (Amanatides–Woo in `f64`) and stop at the boundary of the first occupied pixel, the
//!   exact intersection of the ray with that pixel's square. Pixels are closed squares:
//!   a ray that only touches a corner or runs along an edge of an occupied pixel hits it.
//! - [`World::nearest_in_cone`]: the surface point nearest to a cone's apex within the
//!   cone's angular window, which is what a sonar or IR sensor reports ("Occupancy grids
//!   building by sonar and mobile robot": "the
//!   ultrasonic sensor detects the closest reflecting surface inside its angular detection
//!   range"). Analytic for segments and circles; for images, the occupied region's
//!   boundary is turned once into axis-aligned segments (runs of pixel edges between an
//!   occupied and a non-occupied pixel), so the answer is exact for images too. The
//!   nearest point of a region seen from outside it always lies on its boundary.
//! - [`World::clearance`]: how far a point is from the nearest obstacle (negative or zero
//!   inside one), for the wander path.
//!
//! Unknown pixels of an image world do not stop beams (nothing is known to be there) but
//! are not free space for the robot to drive through either.

pub mod grid;
pub mod vector;

pub use grid::GridWorld;
pub use vector::{BoxShape, VectorWorld};

use super::geom::{Cone, Hit, Vec2};
use crate::{Error, Result};
use std::path::Path;

/// An axis-aligned rectangle, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// The lower-left corner.
    pub min: Vec2,
    /// The upper-right corner.
    pub max: Vec2,
}

impl Aabb {
    /// Whether `p` lies inside or on the rectangle.
    pub fn contains(&self, p: Vec2) -> bool {
        p.x >= self.min.x && p.x <= self.max.x && p.y >= self.min.y && p.y <= self.max.y
    }
    /// Distance from an inside point to the nearest side.
    fn inner_distance(&self, p: Vec2) -> f64 {
        (p.x - self.min.x)
            .min(self.max.x - p.x)
            .min(p.y - self.min.y)
            .min(self.max.y - p.y)
    }
}

/// A world.
#[derive(Clone, Debug)]
pub enum World {
    Vector(VectorWorld),
    Grid(GridWorld),
}

impl World {
    /// Reads a world: `.toml` is a vector description, `.yaml` a map_server map.
    pub fn load(path: &Path) -> Result<World> {
        match path.extension().and_then(|e| e.to_str()) {
            Some("toml") => {
                let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
                let name = path
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default();
                VectorWorld::from_toml_str(&text, &name)
                    .map(World::Vector)
                    .map_err(|message| Error::Input {
                        path: path.to_path_buf(),
                        message,
                    })
            }
            Some("yaml" | "yml") => GridWorld::load(path).map(World::Grid),
            _ => Err(Error::Input {
                path: path.to_path_buf(),
                message: "a world is a vector description (.toml) or a map_server map (.yaml)"
                    .into(),
            }),
        }
    }

    /// The world's name: its description's `name`, or its file's stem.
    pub fn name(&self) -> &str {
        match self {
            World::Vector(v) => &v.name,
            World::Grid(g) => &g.name,
        }
    }

    /// The first surface met by the ray from `origin` along the unit vector `dir`, within
    /// `max_range` metres.
    pub fn cast_ray(&self, origin: Vec2, dir: Vec2, max_range: f64) -> Option<Hit> {
        let hit = match self {
            World::Vector(v) => v.cast_ray(origin, dir),
            World::Grid(g) => g.cast_ray(origin, dir, max_range),
        };
        hit.filter(|h| h.dist <= max_range)
    }

    /// The surface point nearest to the cone's apex within its window, within
    /// `max_range` metres.
    pub fn nearest_in_cone(&self, cone: &Cone, max_range: f64) -> Option<Hit> {
        let hit = match self {
            World::Vector(v) => v.nearest_in_cone(cone),
            World::Grid(g) => g.nearest_in_cone(cone, max_range),
        };
        hit.filter(|h| h.dist <= max_range)
    }

    /// Distance from `p` to the nearest obstacle or to the world's edge; zero or negative
    /// where the robot cannot be.
    pub fn clearance(&self, p: Vec2) -> f64 {
        match self {
            World::Vector(v) => v.clearance(p),
            World::Grid(g) => g.clearance_at(p),
        }
    }

    /// The rectangle the world (and its truth map) covers.
    pub fn extent(&self) -> Aabb {
        match self {
            World::Vector(v) => v.extent(),
            World::Grid(g) => g.extent(),
        }
    }

    /// A start point given by the world description.
    pub fn start(&self) -> Option<Vec2> {
        match self {
            World::Vector(v) => v.start,
            World::Grid(_) => None,
        }
    }

    /// The smoothed surface normal at a hit, for the incidence angle of specular
    /// reflection. Vector worlds have exact normals; an image's pixel faces are only ever
    /// horizontal or vertical, so a diagonal wall would look like a staircase whose faces
    /// meet every beam at 0° or 90°. The normal is instead estimated from the occupied
    /// pixels around the hit: the sum of the unit vectors from their centres to the hit
    /// point, within 2.5 pixels. On a straight wall the components along it cancel.
    pub fn smooth_normal(&self, hit: &Hit) -> Vec2 {
        match self {
            World::Vector(_) => hit.normal,
            World::Grid(g) => g.smooth_normal(hit),
        }
    }
}
