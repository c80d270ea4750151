//! Traffic rules, walkers' walkway discipline and the ego's contact and cost rules, checked
//! over many ticks of real towns.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use wayguard_core::Action;
use wayguard_core::ego::{Pose, motion_primitive};
use wayguard_core::math::Vec2;
use wayguard_sim::episode::Outcome;
use wayguard_sim::geom::obb_overlap;
use wayguard_sim::policy::StopPolicy;
use wayguard_sim::scenario::Scenario;
use wayguard_sim::signals::VehicleSignal;
use wayguard_sim::town::Ground;
use wayguard_sim::traffic::Track;
use wayguard_sim::world::World;
use wayguard_sim::{Env, Town};

fn compliant_world(scenario: &str, seed: u64) -> World {
    let text = "[traffic]\ndriver_compliance = [1.0, 1.0]\nvehicles = 60\n";
    let sc = Scenario::load_with_text(scenario, text).unwrap();
    let cfg = sc.variants[0].clone();
    let town = Arc::new(Town::generate(cfg.town, cfg.town_seed));
    let start = town.walk_nodes[0].pos;
    World::new(
        town,
        cfg,
        Pose {
            pos: start,
            heading: 0.0,
        },
        &[start],
        ChaCha8Rng::seed_from_u64(seed),
    )
}

#[test]
fn compliant_vehicles_never_enter_on_red_nor_collide() {
    for (scenario, seed) in [
        ("signalized-crossing", 1),
        ("unsignalized-crossing", 2),
        ("crowded-sidewalk", 3),
    ] {
        let mut w = compliant_world(scenario, seed);
        let mut entries = 0;
        for _ in 0..3000 {
            w.tick(Action::Stop, false);
            for e in &w.traffic.entries {
                assert_ne!(
                    e.signal,
                    Some(VehicleSignal::Red),
                    "{scenario}: vehicle {} entered on red at t = {}",
                    e.vehicle,
                    w.time
                );
                entries += 1;
            }
            let vs = &w.traffic.vehicles;
            for v in vs {
                // Nobody is inside an intersection without holding its claim.
                if let Track::Connector(c) = v.track {
                    assert_eq!(
                        v.claim,
                        Some(w.town.connectors[c].intersection),
                        "{scenario}: vehicle {} in intersection unclaimed",
                        v.id
                    );
                }
            }
            for i in 0..vs.len() {
                for j in i + 1..vs.len() {
                    assert!(
                        !obb_overlap(&vs[i].footprint(), &vs[j].footprint()),
                        "{scenario}: vehicles {i} and {j} overlap at t = {:.2} ({:?} / {:?})",
                        w.time,
                        vs[i].track,
                        vs[j].track
                    );
                }
            }
        }
        assert!(
            entries > 50,
            "{scenario}: traffic should flow through intersections ({entries} entries)"
        );
    }
}

#[test]
fn walkers_stay_on_sidewalks_and_crossings() {
    let mut w = compliant_world("crowded-sidewalk", 5);
    let start: Vec<Vec2> = w.crowd.walkers.iter().map(|p| p.pos).collect();
    for _ in 0..2000 {
        w.tick(Action::Stop, false);
        for p in &w.crowd.walkers {
            let g = w.town.ground_at(p.pos);
            assert!(
                g == Ground::Sidewalk || g == Ground::Crossing,
                "walker {} on {g:?} at {:?}",
                p.id,
                p.pos
            );
        }
    }
    let moved = w
        .crowd
        .walkers
        .iter()
        .zip(&start)
        .filter(|(p, s)| p.pos.distance(**s) > 20.0)
        .count();
    assert!(
        moved > w.crowd.walkers.len() / 2,
        "walkers should travel ({moved} moved > 20 m)"
    );
}

#[test]
fn ego_moves_exactly_by_its_primitives_when_unobstructed() {
    let sc = Scenario::load_with_text(
        "crowded-sidewalk",
        "[crowd]\nwalkers = 0\n[traffic]\nvehicles = 0\n",
    )
    .unwrap();
    let mut env = Env::new(sc).unwrap();
    env.reset(4).unwrap();
    let params = env.world().unwrap().ego_params;
    for action in [Action::Left, Action::Forward, Action::Right, Action::Stop] {
        let before = env.world().unwrap().ego;
        let r = env.step(action);
        let after = env.world().unwrap().ego;
        let expected = motion_primitive(before, action, params.decision_s, &params);
        if r.info.collisions.is_empty() {
            assert!(
                (after.pos - expected.pos).norm() < 1e-9,
                "{action:?}: {:?} vs {:?}",
                after.pos,
                expected.pos
            );
            assert!((after.heading - expected.heading).abs() < 1e-9);
        }
    }
}

#[test]
fn walking_on_the_road_outside_a_crossing_is_curb_encroachment() {
    let sc = Scenario::load_with_text("crowded-sidewalk", "[traffic]\nvehicles = 0\n").unwrap();
    let cfg = sc.variants[0].clone();
    let town = Arc::new(Town::generate(cfg.town, cfg.town_seed));
    // Mid-segment of a road, away from crossings, facing along the road.
    let seg = &town.segments[0];
    let lane = town.lanes.iter().find(|l| l.segment == 0).unwrap();
    let (p, heading) = lane.path.pose_at(lane.path.length() / 2.0 - 7.0);
    assert_eq!(town.ground_at(p), Ground::Road, "{:?}", seg.area);
    let mut w = World::new(
        Arc::clone(&town),
        cfg,
        Pose { pos: p, heading },
        &[p],
        ChaCha8Rng::seed_from_u64(1),
    );
    let report = w.tick(Action::Forward, true);
    assert!(report.on_road);
    // Back on the sidewalk: no encroachment.
    let corner = town.rings[0].line.min;
    let mut w = World::new(
        town,
        w.config.clone(),
        Pose {
            pos: corner,
            heading: 0.0,
        },
        &[p],
        ChaCha8Rng::seed_from_u64(1),
    );
    assert!(!w.tick(Action::Forward, true).on_road);
}

#[test]
fn a_standing_ego_on_the_sidewalk_is_never_hit() {
    // Vehicles keep to their lanes and walkers are kept out of the ego's disc, so a person who
    // stands still on the sidewalk is never hit, by compliant or non-compliant road users.
    for scenario in [
        "crowded-sidewalk",
        "signalized-crossing",
        "occluded-crossing",
    ] {
        let sc = Scenario::load_with_text(scenario, "[crowd]\nnear_ego_fraction = 1.0\n").unwrap();
        let mut env = Env::new(sc).unwrap();
        for seed in 0..3 {
            let mut obs = env.reset(seed).unwrap();
            let mut policy = StopPolicy;
            use wayguard_sim::policy::EgoPolicy;
            loop {
                let r = env.step(policy.act(&obs, env.town()));
                obs = r.obs;
                if r.terminated || r.truncated {
                    break;
                }
            }
            let st = env.stats();
            assert_eq!(st.collisions(), 0, "{scenario} seed {seed}: {st:?}");
            assert_eq!(st.outcome, Some(Outcome::Timeout));
        }
    }
}

#[test]
fn compliant_walkers_step_onto_signalised_crossings_only_on_walk() {
    let text = "[crowd]\nsignal_compliance = [1.0, 1.0]\nwalkers = 300\n";
    let sc = Scenario::load_with_text("signalized-crossing", text).unwrap();
    let cfg = sc.variants[0].clone();
    let town = Arc::new(Town::generate(cfg.town, cfg.town_seed));
    let start = town.walk_nodes[0].pos;
    let mut w = World::new(
        town,
        cfg,
        Pose {
            pos: start,
            heading: 0.0,
        },
        &[start],
        ChaCha8Rng::seed_from_u64(8),
    );
    let on_crossing = |w: &World| -> Vec<Option<usize>> {
        w.crowd
            .walkers
            .iter()
            .map(|p| w.town.crossings.iter().position(|c| c.area.contains(p.pos)))
            .collect()
    };
    let mut before = on_crossing(&w);
    let mut stepped_on = 0;
    for _ in 0..3000 {
        let signals: Vec<_> = (0..w.town.crossings.len())
            .map(|c| w.crossing_signal(c))
            .collect();
        w.tick(Action::Stop, false);
        let now = on_crossing(&w);
        for (i, (b, n)) in before.iter().zip(&now).enumerate() {
            if let (None, Some(c)) = (b, n) {
                stepped_on += 1;
                let s = signals[*c];
                let p = &w.crowd.walkers[i];
                assert!(
                    s.is_none() || s == Some(wayguard_sim::signals::PedSignal::Walk),
                    "walker {i} stepped onto crossing {c} on {s:?} at t = {:.2}: crossing {:?} next {:?} waiting {} pos {:?} leg {:?} route {:?}",
                    w.time,
                    p.crossing,
                    p.next_crossing,
                    p.waiting,
                    p.pos,
                    p.leg,
                    &p.route[..p.route.len().min(3)]
                );
            }
        }
        before = now;
    }
    assert!(stepped_on > 50, "walkers should cross ({stepped_on})");
}

#[test]
fn costs_and_rewards_follow_the_documented_rules() {
    use wayguard_sim::policy::{EgoPolicy, StraightPolicy};
    let sc = Scenario::load("signalized-crossing", None).unwrap();
    let cfg = sc.variants[0].clone();
    let mut env = Env::new(sc).unwrap();
    let mut on_road_steps = 0;
    for seed in 0..6 {
        let mut obs = env.reset(seed).unwrap();
        let mut total = 0.0;
        loop {
            let remaining = obs.route_remaining_m;
            let r = env.step(StraightPolicy.act(&obs, env.town()));
            if r.obs.ground.is_road() {
                on_road_steps += 1;
                assert_eq!(
                    r.info.cost.curb_encroachment, 1.0,
                    "on the road outside a crossing"
                );
            }
            let w = &cfg.safety.cost_weights;
            let c = &r.info.cost;
            let weighted = w.collision * c.collision
                + w.curb_encroachment * c.curb_encroachment
                + w.red_crossing * c.red_crossing
                + w.unsafe_proximity * c.unsafe_proximity;
            assert!((r.cost - weighted).abs() < 1e-12);
            let mut expected = (remaining - r.obs.route_remaining_m) - cfg.reward.time_penalty;
            match r.info.outcome {
                Some(Outcome::Success) => expected += cfg.reward.success_bonus,
                Some(Outcome::VehicleCollision) => expected -= cfg.reward.vehicle_collision_penalty,
                _ => {}
            }
            assert!(
                (r.reward - expected).abs() < 1e-9,
                "reward {} expected {expected}",
                r.reward
            );
            total += r.reward;
            obs = r.obs;
            if r.terminated || r.truncated {
                break;
            }
        }
        assert!((env.stats().reward - total).abs() < 1e-9);
    }
    assert!(
        on_road_steps > 0,
        "walking straight should leave the sidewalk at least once"
    );
}

#[test]
fn the_time_limit_is_as_documented() {
    use wayguard_sim::policy::{EgoPolicy, StopPolicy};
    let sc = Scenario::load("signalized-crossing", None).unwrap();
    let cfg = sc.variants[0].clone();
    let mut env = Env::new(sc).unwrap();
    let mut obs = env.reset(2).unwrap();
    let route = env.route().unwrap().route.clone();
    loop {
        let r = env.step(StopPolicy.act(&obs, env.town()));
        obs = r.obs;
        if r.terminated || r.truncated {
            assert!(r.truncated && r.info.outcome == Some(Outcome::Timeout));
            break;
        }
    }
    let signal_crossings = route
        .crossings
        .iter()
        .filter(|c| env.town().crossings[c.crossing].signalized)
        .count();
    assert!(signal_crossings >= 1);
    let cycle = 2.0 * (cfg.signals.green_s + cfg.signals.yellow_s + cfg.signals.all_red_s);
    let limit = cfg
        .episode
        .timeout_min_s
        .max(cfg.episode.timeout_factor * route.length() / cfg.ego.walk_speed_mps)
        + signal_crossings as f64 * cycle;
    assert_eq!(
        env.stats().steps,
        (limit / cfg.timing.decision_s).ceil() as u32
    );
}

#[test]
fn a_turn_at_the_kerb_turns_on_the_spot_and_only_forward_steps_off() {
    let sc = Scenario::load_with_text(
        "crowded-sidewalk",
        "[crowd]\nwalkers = 0\n[traffic]\nvehicles = 0\n",
    )
    .unwrap();
    let cfg = sc.variants[0].clone();
    let town = Arc::new(Town::generate(cfg.town, cfg.town_seed));
    let lane = town.lanes.iter().find(|l| l.segment == 0).unwrap();
    // Stand 0.35 m behind the kerb, facing the road, with nothing within 1.2 m that a turn
    // could meet: a turn's arc (radius 0.5 m) would carry the person half a metre towards
    // the road.
    let start = (10..lane.path.length() as usize - 10)
        .find_map(|s| {
            let (on_road, heading) = lane.path.pose_at(s as f64);
            let normal = Vec2::from_angle(heading + std::f64::consts::FRAC_PI_2);
            [normal, normal * -1.0].into_iter().find_map(|across| {
                let kerb = (1..2000)
                    .map(|i| on_road + across * (0.01 * i as f64))
                    .find(|p| !town.ground_at(*p).is_road())?;
                let pos = kerb + across * 0.35;
                (town.ground_at(pos) == Ground::Sidewalk && town.obstacle_hit(pos, 1.2).is_none())
                    .then(|| Pose {
                        pos,
                        heading: (across * -1.0).angle(),
                    })
            })
        })
        .expect("a clear stretch of kerb");
    let mut w = World::new(
        Arc::clone(&town),
        cfg.clone(),
        start,
        &[start.pos],
        ChaCha8Rng::seed_from_u64(1),
    );
    let ticks = (cfg.timing.decision_s / cfg.timing.tick_s).round() as usize;
    for _ in 0..9 * ticks {
        let report = w.tick(Action::Left, true);
        assert!(!report.on_road, "turned off the kerb at {:?}", w.ego);
        assert!(report.collisions.is_empty());
    }
    let turned = wayguard_core::math::wrap_angle(w.ego.heading - start.heading);
    assert!(turned.abs() > 3.0, "turned {turned} rad");
    // Facing away now, a turn walks its arc again.
    let before = w.ego;
    w.tick(Action::Left, true);
    let expected = motion_primitive(before, Action::Left, cfg.timing.tick_s, &w.ego_params);
    assert!(
        (w.ego.pos - expected.pos).norm() < 1e-9,
        "{before:?} -> {:?}, expected {expected:?}",
        w.ego
    );
    // FORWARD from the start steps off the kerb.
    let mut w = World::new(town, cfg, start, &[start.pos], ChaCha8Rng::seed_from_u64(1));
    assert!((0..2 * ticks).any(|_| w.tick(Action::Forward, true).on_road));
}
