//! Vehicles: lane following through intersections, car-following, signals, yielding.
//!
//! Longitudinal control is the Intelligent Driver Model (Treiber, Hennecke and Helbing 2000)
//! applied to the tightest of several constraints: the leader on the vehicle's planned path,
//! the stop line while it may not enter, a zebra crossing with a pedestrian on it (if the
//! driver yields) and any pedestrian inside the vehicle's path. Intersections are managed by
//! claims, a light form of reservation-based intersection control (Dresser and Stone 2008):
//! a vehicle crossing its stop line claims the intersection for its connector, and may do so
//! only when (for a compliant driver) its signal allows it, no vehicle holds a connector that
//! conflicts with its own (paths that meet, or share the origin or the exit lane), its exit
//! lane has room, and (for a left turn) no oncoming vehicle
//! with right of way is about to arrive. Compliant drivers therefore never enter on red and
//! never collide with each other; a non-compliant driver ignores the signal (still respecting
//! claims) and notices pedestrians only at short range.

use crate::geom::Obb;
use crate::scenario::{TrafficConfig, VehicleMix};
use crate::signals::{SignalPlan, VehicleSignal};
use crate::town::{Axis, Lane, Town, Turn};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use wayguard_core::math::Vec2;

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VehicleKind {
    Car,
    Truck,
    Bus,
    Motorcycle,
    Bicycle,
}

impl VehicleKind {
    pub const ALL: [VehicleKind; 5] = [
        VehicleKind::Car,
        VehicleKind::Truck,
        VehicleKind::Bus,
        VehicleKind::Motorcycle,
        VehicleKind::Bicycle,
    ];

    /// Length, width, height in metres.
    pub fn dimensions(self) -> (f64, f64, f64) {
        match self {
            VehicleKind::Car => (4.5, 1.8, 1.5),
            VehicleKind::Truck => (7.5, 2.5, 3.2),
            VehicleKind::Bus => (11.0, 2.55, 3.2),
            VehicleKind::Motorcycle => (2.2, 0.8, 1.4),
            VehicleKind::Bicycle => (1.8, 0.6, 1.7),
        }
    }

    /// IDM maximum acceleration and comfortable deceleration (m/s^2).
    fn idm_accel(self) -> (f64, f64) {
        match self {
            VehicleKind::Car => (1.6, 2.5),
            VehicleKind::Truck => (1.0, 2.0),
            VehicleKind::Bus => (0.9, 2.0),
            VehicleKind::Motorcycle => (2.5, 3.0),
            VehicleKind::Bicycle => (1.0, 2.0),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            VehicleKind::Car => "car",
            VehicleKind::Truck => "truck",
            VehicleKind::Bus => "bus",
            VehicleKind::Motorcycle => "motorcycle",
            VehicleKind::Bicycle => "bicycle",
        }
    }

    fn draw(mix: &VehicleMix, rng: &mut ChaCha8Rng) -> Self {
        let w = [mix.car, mix.truck, mix.bus, mix.motorcycle, mix.bicycle];
        let mut x = rng.random_range(0.0..w.iter().sum::<f64>());
        for (k, wk) in VehicleKind::ALL.into_iter().zip(w) {
            if x < wk {
                return k;
            }
            x -= wk;
        }
        VehicleKind::Car
    }
}

/// IDM parameters shared by all drivers: jam distance, time headway, maximum braking.
const JAM_GAP_M: f64 = 2.0;
const HEADWAY_S: f64 = 1.2;
const MAX_BRAKE: f64 = 8.0;
/// Lookahead along the planned path for leaders and obstacles.
const LOOKAHEAD_M: f64 = 60.0;
/// Range at which attentive / non-compliant drivers react to a pedestrian in their path.
const ATTENTIVE_RANGE_M: f64 = 45.0;
const INATTENTIVE_RANGE_M: f64 = 12.0;
/// A yielding driver stops for a pedestrian on a zebra within this lateral distance of its lane.
const YIELD_LATERAL_M: f64 = 4.0;
/// A left turn waits while an oncoming vehicle with right of way is closer than this (s).
const LEFT_TURN_GAP_S: f64 = 4.0;
/// Speed through turning connectors.
const TURN_SPEED: f64 = 6.0;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Track {
    Lane(usize),
    Connector(usize),
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Vehicle {
    pub id: u32,
    pub kind: VehicleKind,
    pub length: f64,
    pub width: f64,
    pub track: Track,
    /// Arc length of the vehicle's centre along its track.
    pub s: f64,
    pub speed: f64,
    pub desired_speed: f64,
    pub compliant: bool,
    pub yields: bool,
    /// Connector chosen for the end of the current lane.
    pub next_connector: Option<usize>,
    /// Track the vehicle came from (its rear may still be on it).
    pub prev_track: Option<Track>,
    /// Intersection currently claimed.
    pub claim: Option<usize>,
    pub pos: Vec2,
    pub heading: f64,
    /// Unit vector along `heading` (kept to avoid trigonometry on hot paths).
    pub dir: Vec2,
    /// Paint and model variant for the renderer.
    pub style: u32,
}

impl Vehicle {
    pub fn footprint(&self) -> Obb {
        Obb {
            center: self.pos,
            half: Vec2::new(self.length / 2.0, self.width / 2.0),
            heading: self.heading,
        }
    }

    pub fn velocity(&self) -> Vec2 {
        self.dir * self.speed
    }
}

/// A parked vehicle: a static obstacle in a parking strip.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ParkedVehicle {
    pub kind: VehicleKind,
    pub footprint: Obb,
    pub style: u32,
    /// Parked on purpose next to a crossing, hiding it.
    pub occluder: bool,
}

/// A pedestrian on the carriageway, as drivers see it.
#[derive(Clone, Copy, Debug)]
pub struct RoadPedestrian {
    pub pos: Vec2,
    pub radius: f64,
    pub crossing: Option<usize>,
}

/// One stop-line crossing, recorded for tests and audits.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct IntersectionEntry {
    pub vehicle: u32,
    pub intersection: usize,
    pub signal: Option<VehicleSignal>,
    pub compliant: bool,
}

#[derive(Clone, Debug, Default)]
pub struct Traffic {
    pub vehicles: Vec<Vehicle>,
    pub parked: Vec<ParkedVehicle>,
    /// Stop-line crossings during the last tick.
    pub entries: Vec<IntersectionEntry>,
    lane_occupants: Vec<Vec<(f64, u32)>>,
    connector_occupants: Vec<Vec<(f64, u32)>>,
    claims: Vec<Vec<(u32, usize)>>,
}

/// The episode-level draws that shape drivers.
#[derive(Clone, Copy, Debug)]
pub struct DriverDraws {
    pub compliance: f64,
    pub yielding: f64,
}

fn track_path(town: &Town, t: Track) -> &crate::geom::Path {
    match t {
        Track::Lane(l) => &town.lanes[l].path,
        Track::Connector(c) => &town.connectors[c].path,
    }
}

fn lane_axis(town: &Town, lane: &Lane) -> Axis {
    town.segments[lane.segment].axis
}

impl Traffic {
    pub fn spawn(
        town: &Town,
        cfg: &TrafficConfig,
        draws: DriverDraws,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let mut t = Traffic {
            lane_occupants: vec![Vec::new(); town.lanes.len()],
            connector_occupants: vec![Vec::new(); town.connectors.len()],
            claims: vec![Vec::new(); town.intersections.len()],
            ..Default::default()
        };
        let total: f64 = town.lanes.iter().map(|l| l.stop_s.max(0.0)).sum();
        let mut attempts = 0;
        while t.vehicles.len() < cfg.vehicles && attempts < cfg.vehicles * 50 {
            attempts += 1;
            let mut x = rng.random_range(0.0..total);
            let mut lane_id = 0;
            for (i, l) in town.lanes.iter().enumerate() {
                if x < l.stop_s.max(0.0) {
                    lane_id = i;
                    break;
                }
                x -= l.stop_s.max(0.0);
            }
            let lane = &town.lanes[lane_id];
            let s = rng.random_range(0.0..lane.stop_s.max(0.0));
            let kind = VehicleKind::draw(&cfg.mix, rng);
            let (length, width, _) = kind.dimensions();
            if s < length || s > lane.stop_s - length / 2.0 {
                continue;
            }
            let crowded = t.vehicles.iter().any(|v| {
                v.track == Track::Lane(lane_id) && (v.s - s).abs() < (v.length + length) / 2.0 + 8.0
            });
            if crowded {
                continue;
            }
            let desired_speed = match kind {
                VehicleKind::Bicycle => rng.random_range(4.0..6.0),
                _ => cfg.speed_limit_mps * rng.random_range(0.8..1.1),
            };
            let compliant = rng.random_bool(draws.compliance);
            let yields = rng.random_bool(draws.yielding);
            let next_connector = Some(choose_connector(town, lane_id, rng));
            let (pos, dir) = lane.path.point_and_direction_at(s);
            let id = t.vehicles.len() as u32;
            t.vehicles.push(Vehicle {
                id,
                kind,
                length,
                width,
                track: Track::Lane(lane_id),
                s,
                speed: desired_speed * 0.5,
                desired_speed,
                compliant,
                yields,
                next_connector,
                prev_track: None,
                claim: None,
                pos,
                heading: dir.angle(),
                dir,
                style: rng.random_range(0..32),
            });
        }
        t
    }

    /// Parks vehicles in the parking strips, and (if configured) a van or truck just
    /// upstream of each occludable crossing on both sides of the road.
    pub fn park(&mut self, town: &Town, cfg: &TrafficConfig, rng: &mut ChaCha8Rng) {
        let keep_clear: Vec<_> = town.crossings.iter().map(|c| c.area.inset(-5.0)).collect();
        let place = |t: &mut Traffic,
                     kind: VehicleKind,
                     fp: Obb,
                     occluder: bool,
                     rng: &mut ChaCha8Rng|
         -> bool {
            let r = fp.bounding_radius();
            let clash = t.parked.iter().any(|p| {
                p.footprint.center.distance(fp.center) < p.footprint.bounding_radius() + r + 0.8
            });
            if clash {
                return false;
            }
            t.parked.push(ParkedVehicle {
                kind,
                footprint: fp,
                style: rng.random_range(0..32),
                occluder,
            });
            true
        };
        if cfg.occluders_at_crossings {
            for c in town.crossings.iter().filter(|c| c.occludable) {
                for strip in town.parking.iter().filter(|p| p.segment == c.segment) {
                    let dir = Vec2::from_angle(strip.heading);
                    let kind = VehicleKind::Truck;
                    let (len, width, _) = kind.dimensions();
                    let along = c.along_road();
                    let mid = strip.area.center();
                    let base = match strip.axis {
                        Axis::Vertical => Vec2::new(mid.x, along),
                        Axis::Horizontal => Vec2::new(along, mid.y),
                    };
                    let center =
                        base - dir * (crate::town::CROSSWALK_WIDTH / 2.0 + 0.5 + len / 2.0);
                    let fp = Obb {
                        center,
                        half: Vec2::new(len / 2.0, width.min(2.1) / 2.0),
                        heading: strip.heading,
                    };
                    place(self, kind, fp, true, rng);
                }
            }
        }
        if town.parking.is_empty() {
            return;
        }
        let mut attempts = 0;
        let mut placed = 0;
        while placed < cfg.parked_vehicles && attempts < cfg.parked_vehicles * 30 {
            attempts += 1;
            let strip = &town.parking[rng.random_range(0..town.parking.len())];
            let kind = if rng.random_bool(0.85) {
                VehicleKind::Car
            } else {
                VehicleKind::Truck
            };
            let (len, width, _) = kind.dimensions();
            let mid = strip.area.center();
            let (lo, hi) = match strip.axis {
                Axis::Vertical => (strip.area.min.y, strip.area.max.y),
                Axis::Horizontal => (strip.area.min.x, strip.area.max.x),
            };
            if hi - lo < len + 12.0 {
                continue;
            }
            let along = rng.random_range(lo + len / 2.0 + 6.0..hi - len / 2.0 - 6.0);
            let center = match strip.axis {
                Axis::Vertical => Vec2::new(mid.x, along),
                Axis::Horizontal => Vec2::new(along, mid.y),
            };
            let fp = Obb {
                center,
                half: Vec2::new(len / 2.0, width.min(2.1) / 2.0),
                heading: strip.heading,
            };
            if keep_clear.iter().any(|r| r.distance(center) < len / 2.0) {
                continue;
            }
            if place(self, kind, fp, false, rng) {
                placed += 1;
            }
        }
    }

    /// Lists the vehicles on each track by arc length. A vehicle whose rear still hangs over
    /// the track it came from is listed there too (at that track's coordinates), so that a
    /// follower on the previous track sees it.
    fn rebuild_occupancy(&mut self, town: &Town) {
        for l in &mut self.lane_occupants {
            l.clear();
        }
        for c in &mut self.connector_occupants {
            c.clear();
        }
        for v in &self.vehicles {
            match v.track {
                Track::Lane(l) => self.lane_occupants[l].push((v.s, v.id)),
                Track::Connector(c) => self.connector_occupants[c].push((v.s, v.id)),
            }
            if v.s < v.length / 2.0
                && let Some(prev) = v.prev_track
            {
                let s = track_path(town, prev).length() + v.s;
                match prev {
                    Track::Lane(l) => self.lane_occupants[l].push((s, v.id)),
                    Track::Connector(c) => self.connector_occupants[c].push((s, v.id)),
                }
            }
        }
        for l in &mut self.lane_occupants {
            l.sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        for c in &mut self.connector_occupants {
            c.sort_by(|a, b| a.0.total_cmp(&b.0));
        }
    }

    fn occupants(&self, t: Track) -> &[(f64, u32)] {
        match t {
            Track::Lane(l) => &self.lane_occupants[l],
            Track::Connector(c) => &self.connector_occupants[c],
        }
    }

    /// The tracks after the current one, with the distance from the current track's start.
    fn planned(&self, town: &Town, v: &Vehicle) -> [(Option<Track>, f64); 3] {
        let cur_len = track_path(town, v.track).length();
        match v.track {
            Track::Lane(_) => {
                let Some(c) = v.next_connector else {
                    return [(Some(v.track), 0.0), (None, 0.0), (None, 0.0)];
                };
                let clen = town.connectors[c].path.length();
                [
                    (Some(v.track), 0.0),
                    (Some(Track::Connector(c)), cur_len),
                    (
                        Some(Track::Lane(town.connectors[c].to_lane)),
                        cur_len + clen,
                    ),
                ]
            }
            Track::Connector(c) => [
                (Some(v.track), 0.0),
                (Some(Track::Lane(town.connectors[c].to_lane)), cur_len),
                (None, 0.0),
            ],
        }
    }

    /// Advances every vehicle by one tick.
    pub fn tick(
        &mut self,
        town: &Town,
        plan: &SignalPlan,
        t: f64,
        dt: f64,
        peds: &[RoadPedestrian],
        rng: &mut ChaCha8Rng,
    ) {
        self.entries.clear();
        self.rebuild_occupancy(town);
        let accels: Vec<f64> = (0..self.vehicles.len())
            .map(|i| self.acceleration(town, plan, t, i, peds))
            .collect();
        for (i, accel) in accels.into_iter().enumerate() {
            self.advance(town, plan, t, dt, i, accel, rng);
        }
    }

    fn acceleration(
        &self,
        town: &Town,
        plan: &SignalPlan,
        t: f64,
        i: usize,
        peds: &[RoadPedestrian],
    ) -> f64 {
        let v = &self.vehicles[i];
        let (a_max, b) = v.kind.idm_accel();
        let mut v0 = v.desired_speed;
        let planned = self.planned(town, v);
        let cur_len = track_path(town, v.track).length();
        if let Track::Connector(c) = v.track
            && town.connectors[c].turn != Turn::Straight
        {
            v0 = v0.min(TURN_SPEED);
        }
        // Slow for a coming turn from where comfortable braking needs to start.
        let turn_braking = (v.speed * v.speed - TURN_SPEED * TURN_SPEED).max(0.0) / (2.0 * b) + 5.0;
        if let (Track::Lane(_), Some(c)) = (v.track, v.next_connector)
            && town.connectors[c].turn != Turn::Straight
            && cur_len - v.s < turn_braking
        {
            v0 = v0.min(TURN_SPEED);
        }
        let idm = |gap: f64, dv: f64| -> f64 {
            let s_star = JAM_GAP_M
                + (v.speed * HEADWAY_S + v.speed * dv / (2.0 * (a_max * b).sqrt())).max(0.0);
            // Plain products, not powi: powi's precision is platform-dependent.
            let q = s_star / gap.max(0.05);
            -a_max * q * q
        };
        let ratio = v.speed / v0.max(0.1);
        let free = a_max * (1.0 - ratio * ratio * ratio * ratio);
        let mut constraint = 0.0_f64;
        // Leader on the planned path.
        if let Some((gap, leader_speed)) = self.leader(v, &planned) {
            constraint = constraint.min(idm(gap, v.speed - leader_speed));
        }
        // Stop line while entry is not allowed.
        if let Track::Lane(l) = v.track
            && v.claim != Some(town.lanes[l].to_intersection)
        {
            let lane = &town.lanes[l];
            let to_line = lane.stop_s - (v.s + v.length / 2.0);
            if to_line > -0.5 && to_line < LOOKAHEAD_M && !self.may_enter(town, plan, t, i, to_line)
            {
                constraint = constraint.min(idm(to_line.max(0.0) + JAM_GAP_M * 0.5, v.speed));
            }
        }
        // Zebra crossings with a pedestrian on them, for drivers who yield.
        if v.yields {
            for &(track, offset) in planned.iter() {
                let Some(Track::Lane(l)) = track else {
                    continue;
                };
                let lane = &town.lanes[l];
                for lc in &lane.crossings {
                    let front = v.s + v.length / 2.0;
                    let to_zebra = offset + lc.s0 - 1.0 - front;
                    if !(-0.2..=35.0).contains(&to_zebra) {
                        continue;
                    }
                    let occupied = peds.iter().any(|p| {
                        p.crossing == Some(lc.crossing)
                            && lane.path.project(p.pos).1.abs()
                                < crate::town::LANE_WIDTH / 2.0 + YIELD_LATERAL_M
                    });
                    if occupied {
                        constraint = constraint.min(idm(to_zebra.max(0.0) + 0.5, v.speed));
                    }
                }
            }
        }
        // Pedestrians inside the path.
        let range = if v.compliant {
            ATTENTIVE_RANGE_M
        } else {
            INATTENTIVE_RANGE_M
        };
        let forward = v.dir;
        for p in peds {
            let rel = p.pos - v.pos;
            if rel.norm() > range + v.length || rel.dot(forward) < 0.0 {
                continue;
            }
            for &(track, offset) in planned.iter() {
                let Some(track) = track else { continue };
                let path = track_path(town, track);
                let (sp, lat) = path.project(p.pos);
                if lat.abs() > v.width / 2.0 + p.radius + 0.4 {
                    continue;
                }
                let ahead = offset + sp - v.s;
                if ahead <= 0.0 || (sp <= 0.0 && offset > 0.0) || sp >= path.length() {
                    continue;
                }
                let gap = ahead - v.length / 2.0 - p.radius;
                if gap < range {
                    constraint = constraint.min(idm(gap.max(0.0) + 0.5, v.speed));
                }
                break;
            }
        }
        (free + constraint).clamp(-MAX_BRAKE, a_max)
    }

    /// Gap to and speed of the nearest vehicle ahead on the planned path.
    fn leader(&self, v: &Vehicle, planned: &[(Option<Track>, f64); 3]) -> Option<(f64, f64)> {
        for &(track, offset) in planned {
            let Some(track) = track else { continue };
            let ahead = self
                .occupants(track)
                .iter()
                .find(|&&(s, id)| id != v.id && (offset > 0.0 || s > v.s));
            if let Some(&(s, id)) = ahead {
                let o = &self.vehicles[id as usize];
                let gap = offset + s - v.s - (o.length + v.length) / 2.0;
                return (gap < LOOKAHEAD_M).then_some((gap, o.speed));
            }
        }
        None
    }

    /// Whether vehicle `i` may cross its stop line now. `to_line` is the distance from its
    /// front to the line.
    fn may_enter(&self, town: &Town, plan: &SignalPlan, t: f64, i: usize, to_line: f64) -> bool {
        let v = &self.vehicles[i];
        let Track::Lane(l) = v.track else { return true };
        let Some(c) = v.next_connector else {
            return false;
        };
        let lane = &town.lanes[l];
        let inter = &town.intersections[lane.to_intersection];
        if v.compliant && inter.signalized {
            match plan.vehicle(lane_axis(town, lane), t, plan.offset_of(inter)) {
                VehicleSignal::Green => {}
                VehicleSignal::Yellow => {
                    let (_, b) = v.kind.idm_accel();
                    let stopping = v.speed * v.speed / (2.0 * b);
                    if stopping < to_line {
                        return false;
                    }
                }
                VehicleSignal::Red => return false,
            }
        }
        let conn = &town.connectors[c];
        let blocked = self.claims[lane.to_intersection]
            .iter()
            .any(|&(other, oc)| other != v.id && conn.conflicts.contains(&oc));
        if blocked {
            return false;
        }
        if let Some(&(s, id)) = self.lane_occupants[conn.to_lane].first() {
            let o = &self.vehicles[id as usize];
            if s - o.length / 2.0 < v.length + 1.5 {
                return false;
            }
        }
        if conn.turn == Turn::Left {
            for (j, o) in self.vehicles.iter().enumerate() {
                if j == i || o.claim.is_some() {
                    continue;
                }
                let (Track::Lane(ol), Some(oc)) = (o.track, o.next_connector) else {
                    continue;
                };
                let olane = &town.lanes[ol];
                if olane.to_intersection != lane.to_intersection || !conn.conflicts.contains(&oc) {
                    continue;
                }
                if town.connectors[oc].turn == Turn::Left {
                    continue;
                }
                let o_signal = plan.vehicle(lane_axis(town, olane), t, plan.offset_of(inter));
                if o.compliant && o_signal == VehicleSignal::Red {
                    continue;
                }
                let dist = olane.stop_s - (o.s + o.length / 2.0);
                if dist > -0.5 && dist < o.speed.max(0.1) * LEFT_TURN_GAP_S {
                    return false;
                }
            }
        }
        true
    }

    #[allow(clippy::too_many_arguments)]
    fn advance(
        &mut self,
        town: &Town,
        plan: &SignalPlan,
        t: f64,
        dt: f64,
        i: usize,
        accel: f64,
        rng: &mut ChaCha8Rng,
    ) {
        let mut speed = (self.vehicles[i].speed + accel * dt).max(0.0);
        let mut ds = (self.vehicles[i].speed + speed) * 0.5 * dt;
        // Entering the intersection is decided at the stop line: no vehicle moves its front
        // past the line without a claim on that intersection (even one that rounding left a
        // hair past it).
        if let Track::Lane(l) = self.vehicles[i].track
            && self.vehicles[i].claim != Some(town.lanes[l].to_intersection)
        {
            let lane = &town.lanes[l];
            let v = &self.vehicles[i];
            let front = v.s + v.length / 2.0;
            if front + ds > lane.stop_s {
                if self.may_enter(town, plan, t, i, lane.stop_s - front) {
                    let inter = lane.to_intersection;
                    let c = v
                        .next_connector
                        .expect("a lane vehicle has a connector planned");
                    let signal = town.intersections[inter].signalized.then(|| {
                        plan.vehicle(
                            lane_axis(town, lane),
                            t,
                            plan.offset_of(&town.intersections[inter]),
                        )
                    });
                    self.entries.push(IntersectionEntry {
                        vehicle: v.id,
                        intersection: inter,
                        signal,
                        compliant: v.compliant,
                    });
                    self.claims[inter].push((v.id, c));
                    self.vehicles[i].claim = Some(inter);
                } else {
                    // A hard stop at the line: the driver may not enter.
                    ds = (lane.stop_s - front).max(0.0);
                    speed = 0.0;
                }
            }
        }
        let v = &mut self.vehicles[i];
        v.speed = speed;
        v.s += ds;
        loop {
            let len = track_path(town, v.track).length();
            if v.s <= len {
                break;
            }
            v.s -= len;
            match v.track {
                Track::Lane(_) => {
                    let c = v.next_connector.take().expect("planned connector");
                    v.prev_track = Some(v.track);
                    v.track = Track::Connector(c);
                }
                Track::Connector(c) => {
                    let lane = town.connectors[c].to_lane;
                    v.prev_track = Some(v.track);
                    v.track = Track::Lane(lane);
                    v.next_connector = Some(choose_connector(town, lane, rng));
                }
            }
        }
        if let (Some(inter), Track::Lane(_)) = (v.claim, v.track)
            && !matches!(v.track, Track::Lane(l) if town.lanes[l].to_intersection == inter)
            && v.s - v.length / 2.0 > 0.0
        {
            v.claim = None;
            let id = v.id;
            self.claims[inter].retain(|&(o, _)| o != id);
        }
        let v = &mut self.vehicles[i];
        // The body spans the chord between its front and rear points on the path, as a real
        // vehicle's axles both follow the lane: on a curve it cuts inside (off-tracking)
        // rather than swinging its rear out across the neighbouring lane.
        let front = chain_point(town, v, v.s + v.length / 2.0);
        let rear = chain_point(town, v, v.s - v.length / 2.0);
        let chord = front - rear;
        v.pos = (front + rear) * 0.5;
        v.dir = chord.normalized();
        v.heading = v.dir.angle();
    }
}

/// A point `s` metres along a vehicle's track chain: the previous track for negative `s`, the
/// next planned track beyond the current one's end.
fn chain_point(town: &Town, v: &Vehicle, s: f64) -> Vec2 {
    let cur = track_path(town, v.track);
    if s < 0.0 {
        if let Some(prev) = v.prev_track {
            let p = track_path(town, prev);
            return p.point_at(p.length() + s);
        }
        return cur.point_at(s);
    }
    if s > cur.length() {
        let next = match v.track {
            Track::Lane(_) => v.next_connector.map(Track::Connector),
            Track::Connector(c) => Some(Track::Lane(town.connectors[c].to_lane)),
        };
        if let Some(next) = next {
            return track_path(town, next).point_at(s - cur.length());
        }
    }
    cur.point_at(s)
}

/// Picks the connector a vehicle takes at the end of `lane`: straight 50 %, else a turn.
fn choose_connector(town: &Town, lane: usize, rng: &mut ChaCha8Rng) -> usize {
    let options = &town.lanes[lane].connectors;
    let weights: Vec<f64> = options
        .iter()
        .map(|&c| {
            if town.connectors[c].turn == Turn::Straight {
                2.0
            } else {
                1.0
            }
        })
        .collect();
    let mut x = rng.random_range(0.0..weights.iter().sum::<f64>());
    for (&c, w) in options.iter().zip(weights) {
        if x < w {
            return c;
        }
        x -= w;
    }
    *options.last().expect("every lane has a connector")
}
