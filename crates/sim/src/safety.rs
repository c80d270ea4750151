//! Surrogate safety measures of the ego against every nearby road user (FHWA SSAM style).
//!
//! * Time-to-collision (TTC): under constant velocities, the time until the ego's disc
//!   touches another road user's footprint (disc for walkers, oriented box for vehicles),
//!   from [`crate::geom`]. A TTC conflict is counted when TTC drops below the threshold for an
//!   actor that was not in conflict during the previous second.
//! * Post-encroachment time (PET): the time between one road user leaving a conflict area and
//!   the other arriving at it. Conflict areas are the cells of a grid (`pet_cell_m`); each cell
//!   remembers when the ego and when a vehicle last overlapped it. When one of them arrives in a
//!   cell the other left, PET is the time since the other left. As in SSAM, PET is a crossing
//!   measure: arrivals whose directions differ by less than 30 degrees (following in line,
//!   SSAM's rear-end class) are not PET events, and PET is measured against vehicles (walkers
//!   sharing a sidewalk are measured by TTC alone).

use crate::crowd::Crowd;
use crate::geom::{Obb, obb_overlap, ttc_disc_disc, ttc_disc_obb};
use crate::scenario::SafetyConfig;
use crate::traffic::Vehicle;
use rustc_hash::FxHashMap;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use wayguard_core::math::{Rect, Vec2};

/// Which road user a measure refers to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Actor {
    Vehicle(u32),
    Walker(u32),
}

/// SSAM's boundary between rear-end and crossing conflicts (30 degrees), as its cosine.
const COS_MIN_CONFLICT_ANGLE: f64 = 0.866_025_403_784_438_6;
/// PET looks back at most this far.
const PET_LOOKBACK_S: f64 = 5.0;
/// Vehicles farther than this from the ego do not stamp conflict cells.
const PET_RANGE_M: f64 = 30.0;
/// Walkers farther than this are not measured (relative speeds are small).
const WALKER_RANGE_M: f64 = 10.0;
/// Gap that separates two conflicts with the same actor.
const TTC_REARM_S: f64 = 1.0;
const PET_REARM_S: f64 = 3.0;

#[derive(Clone, Copy, Debug)]
struct Stamp {
    ego_t: f64,
    ego_dir: Vec2,
    vehicle_t: f64,
    vehicle_dir: Vec2,
    vehicle: u32,
}

impl Default for Stamp {
    fn default() -> Self {
        Self {
            ego_t: f64::NEG_INFINITY,
            ego_dir: Vec2::ZERO,
            vehicle_t: f64::NEG_INFINITY,
            vehicle_dir: Vec2::ZERO,
            vehicle: u32::MAX,
        }
    }
}

/// What one tick measured.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TickSafety {
    pub min_ttc: Option<(f64, Actor)>,
    pub min_pet: Option<(f64, Actor)>,
    pub new_ttc_conflicts: u32,
    /// The part of `new_ttc_conflicts` against vehicles.
    pub new_vehicle_ttc_conflicts: u32,
    pub new_pet_conflicts: u32,
}

/// The ego as the monitor sees it.
#[derive(Clone, Copy, Debug)]
pub struct EgoMotion {
    pub pos: Vec2,
    pub vel: Vec2,
    pub radius: f64,
}

#[derive(Clone, Debug)]
pub struct SafetyMonitor {
    cfg: SafetyConfig,
    cells: FxHashMap<(i32, i32), Stamp>,
    ego_cells: Vec<(i32, i32)>,
    vehicle_cells: Vec<((i32, i32), u32, Vec2)>,
    ttc_active_until: BTreeMap<Actor, f64>,
    last_pet_event: BTreeMap<Actor, f64>,
    ticks: u64,
}

/// Whether two directions of travel differ by at least SSAM's 30 degrees; a road user
/// standing still counts as crossing. Compares cosines, so no trigonometry is involved.
fn crossing_angle(a: Vec2, b: Vec2) -> bool {
    let (na, nb) = (a.norm(), b.norm());
    na < 1e-9 || nb < 1e-9 || a.dot(b) <= COS_MIN_CONFLICT_ANGLE * na * nb
}

impl SafetyMonitor {
    pub fn new(cfg: &SafetyConfig) -> Self {
        Self {
            cfg: cfg.clone(),
            cells: FxHashMap::default(),
            ego_cells: Vec::new(),
            vehicle_cells: Vec::new(),
            ttc_active_until: BTreeMap::new(),
            last_pet_event: BTreeMap::new(),
            ticks: 0,
        }
    }

    fn cell_of(&self, p: Vec2) -> (i32, i32) {
        (
            (p.x / self.cfg.pet_cell_m).floor() as i32,
            (p.y / self.cfg.pet_cell_m).floor() as i32,
        )
    }

    fn cell_center(&self, c: (i32, i32)) -> Vec2 {
        Vec2::new(
            (c.0 as f64 + 0.5) * self.cfg.pet_cell_m,
            (c.1 as f64 + 0.5) * self.cfg.pet_cell_m,
        )
    }

    /// Cells within `reach` of `c` that a footprint overlaps; `overlaps` is given each cell
    /// as a square.
    fn cells_overlapping(
        &self,
        c: Vec2,
        reach: f64,
        overlaps: impl Fn(&Rect) -> bool,
        out: &mut Vec<(i32, i32)>,
    ) {
        let lo = self.cell_of(c - Vec2::new(reach, reach));
        let hi = self.cell_of(c + Vec2::new(reach, reach));
        let half = self.cfg.pet_cell_m / 2.0;
        for y in lo.1..=hi.1 {
            for x in lo.0..=hi.0 {
                let m = self.cell_center((x, y));
                if overlaps(&Rect::new(m.x - half, m.y - half, m.x + half, m.y + half)) {
                    out.push((x, y));
                }
            }
        }
    }

    /// Measures one tick at time `t` (after everyone has moved).
    pub fn measure(
        &mut self,
        t: f64,
        dt: f64,
        ego: EgoMotion,
        vehicles: &[Vehicle],
        crowd: &Crowd,
    ) -> TickSafety {
        let mut out = TickSafety::default();
        let consider_ttc = |out: &mut TickSafety, ttc: Option<f64>, actor: Actor| {
            if let Some(ttc) = ttc
                && out.min_ttc.is_none_or(|(m, _)| ttc < m)
            {
                out.min_ttc = Some((ttc, actor));
            }
        };
        let mut ttc_hits: Vec<(Actor, f64)> = Vec::new();
        for v in vehicles {
            if v.pos.distance(ego.pos) > self.cfg.measure_range_m {
                continue;
            }
            let ttc = ttc_disc_obb(ego.pos, ego.vel, ego.radius, &v.footprint(), v.velocity());
            consider_ttc(&mut out, ttc, Actor::Vehicle(v.id));
            if let Some(x) = ttc {
                ttc_hits.push((Actor::Vehicle(v.id), x));
            }
        }
        crowd.for_each_near(ego.pos, WALKER_RANGE_M, |_, w| {
            let ttc = ttc_disc_disc(ego.pos, ego.vel, ego.radius, w.pos, w.vel, w.radius);
            consider_ttc(&mut out, ttc, Actor::Walker(w.id));
            if let Some(x) = ttc {
                ttc_hits.push((Actor::Walker(w.id), x));
            }
        });
        for (actor, ttc) in ttc_hits {
            if ttc >= self.cfg.ttc_conflict_s {
                continue;
            }
            let rearmed = self
                .ttc_active_until
                .get(&actor)
                .is_none_or(|&until| t - until > TTC_REARM_S);
            if rearmed {
                out.new_ttc_conflicts += 1;
                if matches!(actor, Actor::Vehicle(_)) {
                    out.new_vehicle_ttc_conflicts += 1;
                }
            }
            self.ttc_active_until.insert(actor, t);
        }
        self.measure_pet(t, dt, ego, vehicles, &mut out);
        self.ticks += 1;
        if self.ticks.is_multiple_of(200) {
            let horizon = t - PET_LOOKBACK_S - 1.0;
            self.cells.retain(|_, s| s.ego_t.max(s.vehicle_t) > horizon);
            self.ttc_active_until
                .retain(|_, &mut until| t - until <= TTC_REARM_S);
            self.last_pet_event
                .retain(|_, &mut at| t - at <= PET_REARM_S);
        }
        out
    }

    fn measure_pet(
        &mut self,
        t: f64,
        dt: f64,
        ego: EgoMotion,
        vehicles: &[Vehicle],
        out: &mut TickSafety,
    ) {
        let continuing = t - 1.5 * dt;
        let mut ego_now = std::mem::take(&mut self.ego_cells);
        ego_now.clear();
        let r = ego.radius;
        self.cells_overlapping(ego.pos, r, |cell| cell.distance(ego.pos) < r, &mut ego_now);
        let mut veh_now = std::mem::take(&mut self.vehicle_cells);
        veh_now.clear();
        let mut scratch = Vec::new();
        for v in vehicles {
            if v.pos.distance(ego.pos) > PET_RANGE_M {
                continue;
            }
            let fp: Obb = v.footprint();
            scratch.clear();
            // A cell whose centre is inside the box overlaps it; one whose centre is farther
            // than half the cell's diagonal cannot; the rest get the exact test.
            let half_diagonal = self.cfg.pet_cell_m * std::f64::consts::FRAC_1_SQRT_2;
            let frame = fp.frame();
            let overlaps = |cell: &Rect| {
                let d = frame.distance(cell.center());
                d <= 0.0
                    || (d <= half_diagonal
                        && obb_overlap(
                            &fp,
                            &Obb {
                                center: cell.center(),
                                half: cell.size() * 0.5,
                                heading: 0.0,
                            },
                        ))
            };
            self.cells_overlapping(v.pos, fp.bounding_radius(), overlaps, &mut scratch);
            let dir = v.velocity();
            veh_now.extend(scratch.iter().map(|&c| (c, v.id, dir)));
        }
        veh_now.sort_by_key(|a| a.0);
        let vehicle_here = |c: (i32, i32)| veh_now.binary_search_by_key(&c, |a| a.0).is_ok();
        let threshold = self.cfg.pet_conflict_s;
        let record =
            |out: &mut TickSafety, pet: f64, actor: Actor, last: &mut BTreeMap<Actor, f64>| {
                if out.min_pet.is_none_or(|(m, _)| pet < m) {
                    out.min_pet = Some((pet, actor));
                }
                if pet < threshold {
                    let rearmed = last.get(&actor).is_none_or(|&at| t - at > PET_REARM_S);
                    if rearmed {
                        out.new_pet_conflicts += 1;
                        last.insert(actor, t);
                    }
                }
            };
        // The ego arrives where a vehicle was.
        for &c in &ego_now {
            let s = self.cells.get(&c).copied().unwrap_or_default();
            let arrival = s.ego_t < continuing;
            if arrival
                && s.vehicle != u32::MAX
                && !vehicle_here(c)
                && t - s.vehicle_t <= PET_LOOKBACK_S
                && crossing_angle(ego.vel, s.vehicle_dir)
            {
                record(
                    out,
                    t - s.vehicle_t,
                    Actor::Vehicle(s.vehicle),
                    &mut self.last_pet_event,
                );
            }
        }
        // A vehicle arrives where the ego was.
        for &(c, id, dir) in &veh_now {
            let s = self.cells.get(&c).copied().unwrap_or_default();
            let arrival = !(s.vehicle == id && s.vehicle_t >= continuing);
            if arrival
                && s.ego_t.is_finite()
                && !ego_now.contains(&c)
                && t - s.ego_t <= PET_LOOKBACK_S
                && crossing_angle(dir, s.ego_dir)
            {
                record(
                    out,
                    t - s.ego_t,
                    Actor::Vehicle(id),
                    &mut self.last_pet_event,
                );
            }
        }
        for &c in &ego_now {
            let s = self.cells.entry(c).or_default();
            s.ego_t = t;
            s.ego_dir = ego.vel;
        }
        for &(c, id, dir) in &veh_now {
            let s = self.cells.entry(c).or_default();
            s.vehicle_t = t;
            s.vehicle = id;
            s.vehicle_dir = dir;
        }
        self.ego_cells = ego_now;
        self.vehicle_cells = veh_now;
    }
}
