//! Same config and seed give bit-identical episodes; different seeds differ.

use wayguard_core::{Action, EgoParams};
use wayguard_sim::policy::{EgoPolicy, HeuristicPolicy, RandomPolicy};
use wayguard_sim::{Env, Scenario, VecEnv};

/// Everything that moves, as exact bit patterns.
fn fingerprint(env: &Env) -> Vec<u64> {
    let w = env.world().expect("reset");
    let mut out = vec![
        w.ego.pos.x.to_bits(),
        w.ego.pos.y.to_bits(),
        w.ego.heading.to_bits(),
    ];
    for v in &w.traffic.vehicles {
        out.extend([v.pos.x.to_bits(), v.pos.y.to_bits(), v.speed.to_bits()]);
    }
    for p in &w.crowd.walkers {
        out.extend([p.pos.x.to_bits(), p.pos.y.to_bits()]);
    }
    out
}

fn run(scenario: &str, seed: u64, steps: usize) -> (Vec<Vec<u64>>, String) {
    let sc = Scenario::load(scenario, None).unwrap();
    let c = &sc.variants[0];
    let params = EgoParams::new(&c.ego, c.timing.decision_s);
    let mut env = Env::new(sc.clone()).unwrap();
    let mut obs = env.reset(seed).unwrap();
    let mut policy = RandomPolicy::new(seed);
    let mut heuristic = HeuristicPolicy::new(params);
    let mut trace = vec![fingerprint(&env)];
    for k in 0..steps {
        let a = if k % 2 == 0 {
            policy.act(&obs, env.town())
        } else {
            heuristic.act(&obs, env.town())
        };
        let r = env.step(a);
        obs = r.obs;
        trace.push(fingerprint(&env));
        if r.terminated || r.truncated {
            break;
        }
    }
    (trace, format!("{:?}", env.stats()))
}

#[test]
fn same_seed_gives_identical_trajectories_and_metrics() {
    for scenario in ["signalized-crossing", "crowded-sidewalk"] {
        let a = run(scenario, 11, 120);
        let b = run(scenario, 11, 120);
        assert_eq!(a.0, b.0, "{scenario}: trajectories differ");
        assert_eq!(a.1, b.1, "{scenario}: metrics differ");
    }
}

#[test]
fn different_seeds_differ() {
    let a = run("signalized-crossing", 1, 40);
    let b = run("signalized-crossing", 2, 40);
    assert_ne!(a.0[0], b.0[0], "initial states should differ");
    assert_ne!(a.0.last(), b.0.last());
}

#[test]
fn vec_env_episodes_do_not_depend_on_thread_count() {
    let sc = Scenario::load("mixed", None).unwrap();
    let trace = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut venv = VecEnv::new(&sc, 3, 42).unwrap();
            let mut out: Vec<u64> = venv
                .reset()
                .unwrap()
                .iter()
                .map(|o| o.ego.pos.x.to_bits())
                .collect();
            for k in 0..60 {
                let actions = [Action::Forward, Action::ALL[k % 4], Action::Left];
                for s in venv.step(&actions).unwrap() {
                    out.push(s.result.obs.ego.pos.y.to_bits());
                    out.push(s.result.reward.to_bits());
                }
            }
            out
        })
    };
    assert_eq!(trace(1), trace(3));
}

#[test]
fn a_reseeded_vec_env_runs_the_episodes_of_a_new_one() {
    let sc = Scenario::load("mixed", None).unwrap();
    let positions = |obs: Vec<wayguard_sim::Observation>| -> Vec<u64> {
        obs.iter().map(|o| o.ego.pos.x.to_bits()).collect()
    };
    let mut fresh = VecEnv::new(&sc, 2, 7).unwrap();
    let mut reused = VecEnv::new(&sc, 2, 8).unwrap();
    reused.reset().unwrap();
    reused.step(&[Action::Forward, Action::Left]).unwrap();
    assert_eq!(
        positions(fresh.reset().unwrap()),
        positions(reused.reseed(7).unwrap())
    );
    for _ in 0..20 {
        let a = fresh.step(&[Action::Forward, Action::Right]).unwrap();
        let b = reused.step(&[Action::Forward, Action::Right]).unwrap();
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.result.reward.to_bits(), y.result.reward.to_bits());
            assert_eq!(
                x.result.obs.ego.pos.y.to_bits(),
                y.result.obs.ego.pos.y.to_bits()
            );
        }
    }
}

#[test]
fn vec_env_reports_the_finished_episode() {
    let sc = Scenario::load_with_text(
        "crowded-sidewalk",
        "[episode]\ntimeout_min_s = 5.0\ntimeout_factor = 1.0\n",
    )
    .unwrap();
    let mut venv = VecEnv::new(&sc, 2, 3).unwrap();
    venv.reset().unwrap();
    let mut finished = 0;
    for _ in 0..400 {
        for s in venv.step(&[Action::Stop, Action::Forward]).unwrap() {
            if let Some(f) = s.finished {
                finished += 1;
                let stats = f.stats;
                assert!(stats.steps > 0 && stats.outcome.is_some(), "{stats:?}");
            }
        }
    }
    assert!(finished >= 2, "episodes should end and reset ({finished})");
}
