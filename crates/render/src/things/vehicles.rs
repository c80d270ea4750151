//! Vehicles: cars, trucks and buses from one body plan each ([`MotorBody`]: paint, wheels,
//! axles and lamps, with the panels that are each kind's own), motorcycles and bicycles.

use super::*;

pub(super) const WHEEL_SIDES: usize = 12;
/// How far a tyre's outer face sits inside the footprint's side.
pub(super) const WHEEL_INSET: f64 = 0.005;
/// Lamps stand this far proud of the body so they are not coplanar with it.
pub(super) const LAMP_DEPTH: f64 = 0.03;
/// The body's sides and ends sit this far inside the footprint, so that tyres and lamps
/// stand proud of them without leaving the footprint.
pub(super) const BODY_INSET: f64 = 0.03;

pub(super) const CAR_WHEEL_RADIUS: f64 = 0.32;
pub(super) const CAR_TYRE_HALF: f64 = 0.11;
pub(super) const CAR_AXLE_INSET: f64 = 0.85;
pub(super) const CAR_BODY_BOTTOM: f64 = 0.25;
/// Top of the lower body, bottom of the windows.
pub(super) const CAR_BELT: f64 = 0.9;
/// Bonnet length: the cabin starts this far behind the front.
pub(super) const CAR_BONNET: f64 = 1.25;
pub(super) const CAR_BOOT: f64 = 0.55;
pub(super) const CAR_ROOF: f64 = 0.06;

pub(super) const TRUCK_WHEEL_RADIUS: f64 = 0.5;
pub(super) const TRUCK_TYRE_HALF: f64 = 0.15;
pub(super) const TRUCK_CAB_LENGTH: f64 = 2.1;
pub(super) const TRUCK_CAB_TOP: f64 = 2.9;
pub(super) const TRUCK_CARGO_BOTTOM: f64 = 1.0;
pub(super) const TRUCK_CHASSIS: (f64, f64) = (0.5, 0.95);

pub(super) const BUS_WHEEL_RADIUS: f64 = 0.5;
pub(super) const BUS_TYRE_HALF: f64 = 0.15;
pub(super) const BUS_BODY_BOTTOM: f64 = 0.3;
pub(super) const BUS_WINDOWS: (f64, f64) = (1.25, 2.75);

/// How high above the ground the bottom of a vehicle's outside is, at most: the body's
/// sills (car, bus), a truck's box body (its cab sits lower, its chassis further in), none for
/// a two-wheeler (its wheels are its outline's lowest part). A camera looking down past a
/// vehicle sees the ground under it; where the lowest vehicle pixel of an image column crosses
/// the vehicle's outline, the ray under it is this high or lower (the wheels and the chassis
/// stand further in), never higher, so a base placed where that ray comes down to this height
/// is never behind the vehicle's side.
pub fn side_bottom_m(kind: VehicleKind) -> f64 {
    match kind {
        VehicleKind::Car => CAR_BODY_BOTTOM,
        VehicleKind::Truck => TRUCK_CARGO_BOTTOM,
        VehicleKind::Bus => BUS_BODY_BOTTOM,
        VehicleKind::Motorcycle | VehicleKind::Bicycle => 0.0,
    }
}

pub(super) const MOTO_WHEEL_RADIUS: f64 = 0.31;
pub(super) const MOTO_TYRE_HALF: f64 = 0.07;
pub(super) const BIKE_WHEEL_RADIUS: f64 = 0.34;
pub(super) const BIKE_TYRE_HALF: f64 = 0.02;
pub(super) const BIKE_TUBE: f64 = 0.018;
pub(super) const BIKE_CRANK: f64 = 0.17;
/// Crank turns per wheel turn (a bicycle's gearing turns the wheel about twice per stroke).
pub(super) const BIKE_CRANK_PER_WHEEL: f64 = 0.5;

/// Appends a vehicle centred at `pos` (on the road, z = 0) facing `heading`.
///
/// `wheel_phase` is the wheels' rotation angle in radians (distance travelled / wheel radius
/// will do); a bicycle's cranks, and so its rider's legs, turn at half of it. Lamps glow when
/// `lights_on`. Motorcycles and bicycles carry a rider labelled `rider` with instance
/// `rider_instance`; without one they are drawn riderless.
#[allow(clippy::too_many_arguments)]
pub fn vehicle(
    mesh: &mut Mesh,
    kind: VehicleKind,
    pos: Vec2,
    heading: f64,
    style: u32,
    instance: u32,
    rider_instance: Option<u32>,
    wheel_phase: f64,
    lights_on: bool,
) {
    let f = LocalAxes::new(pos, heading, 0.0);
    let dims = kind.dimensions();
    vehicle_sized(
        mesh,
        kind,
        f,
        dims,
        style,
        instance,
        rider_instance,
        wheel_phase,
        lights_on,
    );
}

/// [`vehicle`] at the frame `f`, `dims` long, wide and high.
#[allow(clippy::too_many_arguments)]
pub(super) fn vehicle_sized(
    mesh: &mut Mesh,
    kind: VehicleKind,
    f: LocalAxes,
    dims: (f64, f64, f64),
    style: u32,
    instance: u32,
    rider_instance: Option<u32>,
    wheel_phase: f64,
    lights_on: bool,
) {
    match kind {
        VehicleKind::Car => motor_vehicle(
            mesh,
            &CAR_BODY,
            &f,
            dims,
            style,
            instance,
            wheel_phase,
            lights_on,
        ),
        VehicleKind::Truck => motor_vehicle(
            mesh,
            &TRUCK_BODY,
            &f,
            dims,
            style,
            instance,
            wheel_phase,
            lights_on,
        ),
        VehicleKind::Bus => motor_vehicle(
            mesh,
            &BUS_BODY,
            &f,
            dims,
            style,
            instance,
            wheel_phase,
            lights_on,
        ),
        VehicleKind::Motorcycle => {
            motorcycle(mesh, &f, dims, style, instance, wheel_phase, lights_on);
            if let Some(r) = rider_instance {
                motorcycle_rider(mesh, &f, style, r);
            }
        }
        VehicleKind::Bicycle => {
            let crank = wheel_phase * BIKE_CRANK_PER_WHEEL;
            bicycle(
                mesh,
                &f,
                dims,
                style,
                instance,
                wheel_phase,
                crank,
                lights_on,
            );
            if let Some(r) = rider_instance {
                bicycle_rider(mesh, &f, dims, style, r, crank);
            }
        }
    }
}

/// Appends a parked vehicle: the same mesh as [`vehicle`] at the footprint's pose and of its
/// size (a truck in a parking strip is narrower than on the road: what the person bumps into is
/// what the camera sees), lamps off, wheels at rest, nobody on it.
pub fn parked(mesh: &mut Mesh, p: &ParkedVehicle, instance: u32) {
    let f = LocalAxes::new(p.footprint.center, p.footprint.heading, 0.0);
    let dims = (
        2.0 * p.footprint.half.x,
        2.0 * p.footprint.half.y,
        p.kind.dimensions().2,
    );
    vehicle_sized(mesh, p.kind, f, dims, p.style, instance, None, 0.0, false);
}

pub(super) fn vehicle_label(kind: VehicleKind) -> u8 {
    match kind {
        VehicleKind::Car => id::CAR,
        VehicleKind::Truck => id::TRUCK,
        VehicleKind::Bus => id::BUS,
        VehicleKind::Motorcycle => id::MOTORCYCLE,
        VehicleKind::Bicycle => id::BICYCLE,
    }
}

/// The surfaces every motor vehicle has, all with the vehicle's label and instance.
pub(super) struct VehicleSurfaces {
    pub(super) body: u32,
    pub(super) glass: u32,
    pub(super) tyre: u32,
    pub(super) head: u32,
    pub(super) tail: u32,
}

impl VehicleSurfaces {
    pub(super) fn new(
        mesh: &mut Mesh,
        kind: VehicleKind,
        instance: u32,
        body: Rgb,
        lights_on: bool,
    ) -> Self {
        let label = vehicle_label(kind);
        Self {
            body: thing_surface(mesh, label, instance, paint(body)),
            glass: thing_surface(mesh, label, instance, GLASS),
            tyre: thing_surface(mesh, label, instance, RUBBER),
            head: thing_surface(
                mesh,
                label,
                instance,
                lamp(lights_on, HEADLIGHT_LIT, HEADLIGHT_DARK, VEHICLE_LAMP_GLOW),
            ),
            tail: thing_surface(
                mesh,
                label,
                instance,
                lamp(lights_on, TAIL_LIT, TAIL_DARK, VEHICLE_LAMP_GLOW),
            ),
        }
    }
}

/// Head lamps on the front face at `front`, tail lamps on the back face at `back`, both pairs
/// standing `LAMP_DEPTH` proud of a body face that is `LAMP_DEPTH` inside the footprint.
pub(super) fn lamp_pairs(
    mesh: &mut Mesh,
    f: &LocalAxes,
    hl: f64,
    y: (f64, f64),
    head_z: (f64, f64),
    tail_z: (f64, f64),
    sf: &VehicleSurfaces,
) {
    // The lamp boxes reach into the body so they look mounted, not glued on.
    let into_body = 2.0 * LAMP_DEPTH;
    f.block_pair(
        mesh,
        Vec3::new(hl - into_body, y.0, head_z.0),
        Vec3::new(hl, y.1, head_z.1),
        sf.head,
    );
    f.block_pair(
        mesh,
        Vec3::new(-hl, y.0, tail_z.0),
        Vec3::new(-hl + into_body, y.1, tail_z.1),
        sf.tail,
    );
}

/// Where an axle stands: this far behind the front of the footprint, or ahead of its back.
#[derive(Clone, Copy, Debug)]
pub(super) enum Axle {
    FromFront(f64),
    FromBack(f64),
}

/// Signature of a motor vehicle's panels: the mesh, the vehicle's axes, its length, width and
/// height, its style, instance and surfaces.
type Panels = fn(&mut Mesh, &LocalAxes, (f64, f64, f64), u32, u32, &VehicleSurfaces);

/// A motor vehicle's body plan, one per kind (a table in the manner of the backbone's block
/// table): its paints, its wheels and axles and its two lamp rows. What is each kind's own, the
/// panels of its body, is a function in the plan; the builder draws the surfaces, the panels,
/// the wheels, then the lamps, in that order.
pub(super) struct MotorBody {
    pub(super) kind: VehicleKind,
    pub(super) paint: &'static [Rgb],
    pub(super) wheel_radius: f64,
    pub(super) tyre_half: f64,
    pub(super) axles: &'static [Axle],
    /// The lamps' y range as insets from the vehicle's side: from `hw - outer` to `hw - inner`.
    pub(super) lamp_inset: (f64, f64),
    /// Heights of the head lamps and of the tail lamps (bottom, top).
    pub(super) head_z: (f64, f64),
    pub(super) tail_z: (f64, f64),
    pub(super) panels: Panels,
}

pub(super) const CAR_BODY: MotorBody = MotorBody {
    kind: VehicleKind::Car,
    paint: &CAR_PAINT,
    wheel_radius: CAR_WHEEL_RADIUS,
    tyre_half: CAR_TYRE_HALF,
    axles: &[
        Axle::FromFront(CAR_AXLE_INSET),
        Axle::FromBack(CAR_AXLE_INSET),
    ],
    lamp_inset: (0.35, 0.1),
    head_z: (0.62, 0.75),
    tail_z: (0.7, 0.82),
    panels: car_panels,
};

pub(super) const TRUCK_BODY: MotorBody = MotorBody {
    kind: VehicleKind::Truck,
    paint: &TRUCK_CAB,
    wheel_radius: TRUCK_WHEEL_RADIUS,
    tyre_half: TRUCK_TYRE_HALF,
    axles: &[
        Axle::FromFront(1.1),
        Axle::FromBack(1.3),
        Axle::FromBack(2.35),
    ],
    lamp_inset: (0.45, 0.15),
    head_z: (0.75, 0.95),
    tail_z: (1.05, 1.25),
    panels: truck_panels,
};

pub(super) const BUS_BODY: MotorBody = MotorBody {
    kind: VehicleKind::Bus,
    paint: &BUS_PAINT,
    wheel_radius: BUS_WHEEL_RADIUS,
    tyre_half: BUS_TYRE_HALF,
    axles: &[Axle::FromFront(2.6), Axle::FromBack(3.0)],
    lamp_inset: (0.45, 0.15),
    head_z: (0.5, 0.7),
    tail_z: (0.6, 0.9),
    panels: bus_panels,
};

/// A car, truck or bus from its body plan.
#[allow(clippy::too_many_arguments)]
pub(super) fn motor_vehicle(
    mesh: &mut Mesh,
    body: &MotorBody,
    f: &LocalAxes,
    dims: (f64, f64, f64),
    style: u32,
    instance: u32,
    phase: f64,
    lights: bool,
) {
    let (hl, hw) = (dims.0 / 2.0, dims.1 / 2.0);
    let sf = VehicleSurfaces::new(
        mesh,
        body.kind,
        instance,
        palette(body.paint, style),
        lights,
    );
    (body.panels)(mesh, f, dims, style, instance, &sf);
    for &axle in body.axles {
        let x = match axle {
            Axle::FromFront(d) => hl - d,
            Axle::FromBack(d) => -hl + d,
        };
        f.axle(
            mesh,
            x,
            hw,
            body.wheel_radius,
            body.tyre_half,
            phase,
            sf.tyre,
        );
    }
    let (outer, inner) = body.lamp_inset;
    lamp_pairs(
        mesh,
        f,
        hl,
        (hw - outer, hw - inner),
        body.head_z,
        body.tail_z,
        &sf,
    );
}

pub(super) fn car_panels(
    mesh: &mut Mesh,
    f: &LocalAxes,
    (l, w, h): (f64, f64, f64),
    _style: u32,
    _instance: u32,
    sf: &VehicleSurfaces,
) {
    let (hl, hw) = (l / 2.0, w / 2.0);
    f.block(
        mesh,
        Vec3::new(-hl + LAMP_DEPTH, -hw + BODY_INSET, CAR_BODY_BOTTOM),
        Vec3::new(hl - LAMP_DEPTH, hw - BODY_INSET, CAR_BELT),
        sf.body,
    );
    // The glass cabin tapers inwards and its ends rake back, like windscreens do.
    let cabin_bottom = Section {
        back: -hl + CAR_BOOT,
        front: hl - CAR_BONNET,
        half_width: hw - 0.08,
        z: CAR_BELT,
    };
    let cabin_top = Section {
        back: cabin_bottom.back + 0.3,
        front: cabin_bottom.front - 0.5,
        half_width: hw - 0.2,
        z: h - CAR_ROOF,
    };
    f.tapered(mesh, cabin_bottom, cabin_top, sf.glass);
    let roof = Section {
        back: cabin_top.back + 0.02,
        front: cabin_top.front - 0.02,
        half_width: cabin_top.half_width - 0.02,
        z: h,
    };
    f.tapered(mesh, cabin_top, roof, sf.body);
}

pub(super) fn truck_panels(
    mesh: &mut Mesh,
    f: &LocalAxes,
    (l, w, h): (f64, f64, f64),
    style: u32,
    instance: u32,
    sf: &VehicleSurfaces,
) {
    let (hl, hw) = (l / 2.0, w / 2.0);
    let cargo = thing_surface(
        mesh,
        id::TRUCK,
        instance,
        paint(pick(&TRUCK_CARGO, style, SALT_CARGO)),
    );
    let chassis = thing_surface(mesh, id::TRUCK, instance, DARK_METAL);
    let cab_back = hl - TRUCK_CAB_LENGTH;
    f.block(
        mesh,
        Vec3::new(-hl + LAMP_DEPTH, -hw + 0.5, TRUCK_CHASSIS.0),
        Vec3::new(hl - LAMP_DEPTH, hw - 0.5, TRUCK_CHASSIS.1),
        chassis,
    );
    f.block(
        mesh,
        Vec3::new(cab_back, -hw + BODY_INSET, TRUCK_CHASSIS.0 + 0.05),
        Vec3::new(hl - LAMP_DEPTH, hw - BODY_INSET, TRUCK_CAB_TOP),
        sf.body,
    );
    // The box body is the widest part of a truck; it fills the footprint.
    f.block(
        mesh,
        Vec3::new(-hl + LAMP_DEPTH, -hw, TRUCK_CARGO_BOTTOM),
        Vec3::new(cab_back - 0.15, hw, h),
        cargo,
    );
    f.block(
        mesh,
        Vec3::new(hl - 2.0 * LAMP_DEPTH, -hw + 0.2, 1.65),
        Vec3::new(hl, hw - 0.2, 2.6),
        sf.glass,
    );
    f.block_pair(
        mesh,
        Vec3::new(hl - 1.2, hw - 2.0 * BODY_INSET, 1.65),
        Vec3::new(hl - 0.3, hw - 0.01, 2.5),
        sf.glass,
    );
}

pub(super) fn bus_panels(
    mesh: &mut Mesh,
    f: &LocalAxes,
    (l, w, h): (f64, f64, f64),
    _style: u32,
    _instance: u32,
    sf: &VehicleSurfaces,
) {
    let (hl, hw) = (l / 2.0, w / 2.0);
    f.block(
        mesh,
        Vec3::new(-hl + LAMP_DEPTH, -hw + BODY_INSET, BUS_BODY_BOTTOM),
        Vec3::new(hl - LAMP_DEPTH, hw - BODY_INSET, h),
        sf.body,
    );
    // One continuous band of side windows, as on a city bus seen from the kerb.
    f.block_pair(
        mesh,
        Vec3::new(-hl + 0.8, hw - 2.0 * BODY_INSET, BUS_WINDOWS.0),
        Vec3::new(hl - 0.6, hw - 0.01, BUS_WINDOWS.1),
        sf.glass,
    );
    f.block(
        mesh,
        Vec3::new(hl - 2.0 * LAMP_DEPTH, -hw + 0.12, 0.95),
        Vec3::new(hl, hw - 0.12, h - 0.3),
        sf.glass,
    );
    f.block(
        mesh,
        Vec3::new(-hl, -hw + 0.3, 1.8),
        Vec3::new(-hl + 2.0 * LAMP_DEPTH, hw - 0.3, 2.7),
        sf.glass,
    );
}

pub(super) fn motorcycle(
    mesh: &mut Mesh,
    f: &LocalAxes,
    (l, _w, _h): (f64, f64, f64),
    style: u32,
    instance: u32,
    phase: f64,
    lights: bool,
) {
    let hl = l / 2.0;
    let sf = VehicleSurfaces::new(
        mesh,
        VehicleKind::Motorcycle,
        instance,
        palette(&TWO_WHEELER_PAINT, style),
        lights,
    );
    let metal = thing_surface(mesh, id::MOTORCYCLE, instance, DARK_METAL);
    let axle_x = hl - MOTO_WHEEL_RADIUS - 0.02;
    for x in [axle_x, -axle_x] {
        f.wheel(
            mesh,
            Vec3::new(x, 0.0, MOTO_WHEEL_RADIUS),
            MOTO_WHEEL_RADIUS,
            MOTO_TYRE_HALF,
            phase,
            sf.tyre,
        );
    }
    let hub = |x: f64, y: f64| Vec3::new(x, y, MOTO_WHEEL_RADIUS);
    for y in [0.09, -0.09] {
        f.segment(
            mesh,
            hub(-axle_x, y),
            Vec3::new(-0.2, y, 0.35),
            0.03,
            0.02,
            metal,
        );
        f.segment(
            mesh,
            hub(axle_x, y),
            Vec3::new(0.58, y, 0.95),
            0.025,
            0.02,
            metal,
        );
    }
    f.block(
        mesh,
        Vec3::new(-0.25, -0.17, 0.22),
        Vec3::new(0.35, 0.17, 0.58),
        metal,
    );
    f.block(
        mesh,
        Vec3::new(0.0, -0.15, 0.58),
        Vec3::new(0.42, 0.15, 0.82),
        sf.body,
    );
    f.block(
        mesh,
        Vec3::new(-0.62, -0.14, 0.68),
        Vec3::new(0.02, 0.14, 0.8),
        sf.tyre,
    );
    f.block(
        mesh,
        Vec3::new(-0.85, -0.1, 0.6),
        Vec3::new(-0.55, 0.1, 0.72),
        sf.body,
    );
    f.block(
        mesh,
        Vec3::new(0.54, -0.36, 0.95),
        Vec3::new(0.6, 0.36, 0.99),
        metal,
    );
    f.block(
        mesh,
        Vec3::new(0.6, -0.08, 0.8),
        Vec3::new(0.7, 0.08, 0.92),
        sf.head,
    );
    // A small windscreen above the headlamp.
    f.segment(
        mesh,
        Vec3::new(0.64, 0.0, 0.92),
        Vec3::new(0.56, 0.0, 1.12),
        0.005,
        0.17,
        sf.glass,
    );
    f.block(
        mesh,
        Vec3::new(-0.89, -0.06, 0.63),
        Vec3::new(-0.83, 0.06, 0.7),
        sf.tail,
    );
}

#[allow(clippy::too_many_arguments)]
pub(super) fn bicycle(
    mesh: &mut Mesh,
    f: &LocalAxes,
    (l, _w, _h): (f64, f64, f64),
    style: u32,
    instance: u32,
    phase: f64,
    crank: f64,
    lights: bool,
) {
    let hl = l / 2.0;
    let frame = thing_surface(
        mesh,
        id::BICYCLE,
        instance,
        paint(palette(&TWO_WHEELER_PAINT, style)),
    );
    let tyre = thing_surface(mesh, id::BICYCLE, instance, RUBBER);
    let metal = thing_surface(mesh, id::BICYCLE, instance, DARK_METAL);
    let head = thing_surface(
        mesh,
        id::BICYCLE,
        instance,
        lamp(lights, HEADLIGHT_LIT, HEADLIGHT_DARK, VEHICLE_LAMP_GLOW),
    );
    let tail = thing_surface(
        mesh,
        id::BICYCLE,
        instance,
        lamp(lights, TAIL_LIT, TAIL_DARK, VEHICLE_LAMP_GLOW),
    );
    let axle_x = hl - BIKE_WHEEL_RADIUS;
    let (rear, front) = (
        Vec3::new(-axle_x, 0.0, BIKE_WHEEL_RADIUS),
        Vec3::new(axle_x, 0.0, BIKE_WHEEL_RADIUS),
    );
    for hub in [rear, front] {
        f.wheel(mesh, hub, BIKE_WHEEL_RADIUS, BIKE_TYRE_HALF, phase, tyre);
    }
    let (bb, seat, head_top, head_bottom) = bike_joints();
    let t = BIKE_TUBE;
    f.segment(mesh, bb, seat, t, t, frame);
    f.segment(mesh, seat, head_top, t, t, frame);
    f.segment(mesh, bb, head_bottom, t, t, frame);
    f.segment(mesh, head_bottom, head_top, t, t, frame);
    // Stays and fork blades straddle the wheels instead of cutting through them.
    let side = |p: Vec3, y: f64| Vec3::new(p.x, y, p.z);
    for y in [0.05, -0.05] {
        f.segment(mesh, side(rear, y), side(bb, y), t, t, frame);
        f.segment(mesh, side(rear, y), side(seat, y), t, t, frame);
        f.segment(mesh, side(front, y), side(head_bottom, y), t, t, frame);
    }
    let bar = Vec3::new(0.38, 0.0, 1.0);
    f.segment(mesh, head_top, bar, t, t, metal);
    f.block(
        mesh,
        Vec3::new(bar.x - 0.02, -0.26, bar.z - 0.015),
        Vec3::new(bar.x + 0.02, 0.26, bar.z + 0.015),
        metal,
    );
    f.block(
        mesh,
        Vec3::new(seat.x - 0.1, -0.07, seat.z),
        Vec3::new(seat.x + 0.1, 0.07, seat.z + 0.05),
        tyre,
    );
    for pedal in bike_pedals(crank) {
        f.segment(
            mesh,
            Vec3::new(bb.x, pedal.y, bb.z),
            pedal,
            0.015,
            0.01,
            metal,
        );
        let half = Vec3::new(0.05, 0.04, 0.012);
        f.block(mesh, pedal - half, pedal + half, metal);
    }
    f.block(
        mesh,
        Vec3::new(bar.x, -0.04, 0.9),
        Vec3::new(bar.x + 0.06, 0.04, 0.96),
        head,
    );
    f.block(
        mesh,
        Vec3::new(-hl + 0.2, -0.04, 0.8),
        Vec3::new(-hl + 0.26, 0.04, 0.86),
        tail,
    );
}

/// Bottom bracket, seat-tube top, head-tube top and bottom of a bicycle frame.
pub(super) fn bike_joints() -> (Vec3, Vec3, Vec3, Vec3) {
    (
        Vec3::new(0.02, 0.0, 0.3),
        Vec3::new(-0.2, 0.0, 0.88),
        Vec3::new(0.4, 0.0, 0.92),
        Vec3::new(0.44, 0.0, 0.75),
    )
}

/// Left and right pedals at crank angle `crank` (0: left crank forward).
pub(super) fn bike_pedals(crank: f64) -> [Vec3; 2] {
    let (bb, ..) = bike_joints();
    let (c, s) = (cos(crank), sin(crank));
    [
        Vec3::new(bb.x + BIKE_CRANK * c, 0.1, bb.z + BIKE_CRANK * s),
        Vec3::new(bb.x - BIKE_CRANK * c, -0.1, bb.z - BIKE_CRANK * s),
    ]
}
