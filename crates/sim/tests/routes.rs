//! Sampled routes honour the episode's length range and crossing requirement.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use wayguard_sim::Town;
use wayguard_sim::route::{candidate_crossings, sample_route};
use wayguard_sim::scenario::{CrossingRequirement, Range, TownPreset};

#[test]
fn routes_have_the_requested_length_and_crossings() {
    let town = Town::generate(TownPreset::Town03, 7);
    let length = Range { lo: 20.0, hi: 80.0 };
    for req in [
        CrossingRequirement::None,
        CrossingRequirement::Any,
        CrossingRequirement::Signalized,
        CrossingRequirement::Unsignalized,
        CrossingRequirement::Occluded,
    ] {
        let wanted = candidate_crossings(&town, req);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..20 {
            let route = sample_route(&town, req, length, &mut rng).expect("a route");
            let len = route.length();
            assert!(
                (length.lo - 1e-6..=length.hi + 1e-6).contains(&len),
                "{req:?}: length {len}"
            );
            assert!(
                town.ground_at(route.start()).is_walkway()
                    && town.ground_at(route.goal()).is_walkway()
            );
            match req {
                CrossingRequirement::None => assert!(route.crossings.is_empty(), "{req:?}"),
                CrossingRequirement::Any => {}
                _ => assert!(
                    route.crossings.iter().any(|c| wanted.contains(&c.crossing)),
                    "{req:?}"
                ),
            }
            for c in &route.crossings {
                let mid = route.path.point_at((c.s0 + c.s1) / 2.0);
                assert!(town.crossings[c.crossing].area.contains(mid));
            }
        }
    }
}

#[test]
fn every_lane_has_a_way_on_and_the_walk_graph_is_connected() {
    for preset in [TownPreset::Town01, TownPreset::Town02, TownPreset::Town03] {
        let town = Town::generate(preset, 7);
        assert!(
            town.lanes.iter().all(|l| !l.connectors.is_empty()),
            "{preset:?}"
        );
        let reachable = {
            let mut seen = vec![false; town.walk_nodes.len()];
            let mut stack = vec![0];
            while let Some(n) = stack.pop() {
                if std::mem::replace(&mut seen[n], true) {
                    continue;
                }
                stack.extend(town.walk_nodes[n].edges.iter().map(|e| e.to));
            }
            seen.iter().filter(|&&s| s).count()
        };
        assert_eq!(
            reachable,
            town.walk_nodes.len(),
            "{preset:?}: walk graph not connected"
        );
        for c in &town.crossings {
            assert!(
                c.nodes.iter().all(|&n| n < town.walk_nodes.len()),
                "{preset:?}: crossing without ends"
            );
        }
    }
}
