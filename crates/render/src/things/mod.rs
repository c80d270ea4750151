//! Mesh builders for the things standing in the world: vehicles and their riders, people,
//! buildings, street furniture and traffic lights, appended to a [`Mesh`] in the world frame.
//!
//! Every part is a box or a closed prism built in the thing's local frame (x along its
//! heading, y to its left, z up from its base) and moved into the world with `math`'s `sin`
//! and `cos` only, so a mesh is bit-identical on every platform.
//!
//! Labels follow the Cityscapes annotation rules, so that the ground truth the camera renders
//! matches what a model trained on Cityscapes is scored against:
//! - Windows, wheels and lamps are part of their vehicle (same label, same instance): a
//!   Cityscapes vehicle mask is the vehicle's whole outline, glass included.
//! - A person on a bicycle or motorcycle is `rider` with an instance of its own; the
//!   two-wheeler keeps its own label and instance.
//! - Tree trunks are `vegetation`, not `pole`: Cityscapes' vegetation is the whole tree.
//! - Benches are `static` (void): Cityscapes has no bench class and files street furniture
//!   that fits no other class there; it is ignored in evaluation.
//! - A street light's lamp is `pole` (Cityscapes lets small things mounted on a pole take
//!   the pole's label), a sign's panel `traffic sign` and its post `pole`, a signal head's
//!   housing and lamps `traffic light`.
//!
//! Thing classes carry the caller's instance number; stuff classes carry none.
//!
//! The builders by kind: `vehicles` (cars, trucks and buses from their body plans, two-wheelers),
//! `people` (walkers and riders), `furniture` (buildings, fences, benches, street lights,
//! signs, trees) and `traffic_lights`, all from the parts in `geometry` and the materials
//! in `materials`.

use super::mesh::{Material, Mesh, Surface, Texture};
pub use furniture::*;
use geometry::*;
use materials::*;
pub use people::*;
pub use traffic_lights::*;
pub use vehicles::*;
use wayguard_core::labels::id;
use wayguard_core::math::{PI, Vec2, Vec3, cos, sin};
use wayguard_sim::geom::Obb;
use wayguard_sim::town::{Obstacle, ObstacleKind, Shape};
use wayguard_sim::traffic::{ParkedVehicle, VehicleKind};

mod furniture;
mod geometry;
mod materials;
mod people;
#[cfg(test)]
mod tests;
mod traffic_lights;
mod vehicles;

type Rgb = [f32; 3];

const X: Vec3 = Vec3::new(1.0, 0.0, 0.0);
const Y: Vec3 = Vec3::new(0.0, 1.0, 0.0);
const Z: Vec3 = Vec3::new(0.0, 0.0, 1.0);

/// The state of one signal head, as its lamps show it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LampState {
    Red,
    Yellow,
    Green,
    Off,
}
