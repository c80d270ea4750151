//! N environments stepped in parallel threads, with automatic resets.
//!
//! Environment `i` runs episodes with seeds `derive_seed(base, i, k)` for k = 0, 1, ...; so the
//! sequence of episodes of every copy is fixed by the base seed alone, whatever the number of
//! threads. A finished episode is reset inside `step`; its last observation, statistics and
//! town are returned in [`VecStep::finished`].

use crate::episode::{Env, EpisodeStats, Observation, SimError, StepResult, derive_seed};
use crate::scenario::Scenario;
use crate::town::Town;
use rayon::prelude::*;
use std::sync::Arc;
use wayguard_core::ego::Action;

pub struct VecEnv {
    envs: Vec<Env>,
    base_seed: u64,
    episodes: Vec<u64>,
}

/// One environment's step, and the episode it finished, if any.
pub struct VecStep {
    pub result: StepResult,
    pub finished: Option<FinishedEpisode>,
}

/// An episode that ended in a step.
pub struct FinishedEpisode {
    pub last: Observation,
    pub stats: EpisodeStats,
    /// The town it was walked in (the next episode's may differ: a scenario's variants).
    pub town: Arc<Town>,
}

impl VecEnv {
    pub fn new(scenario: &Scenario, n: usize, base_seed: u64) -> Result<Self, SimError> {
        let envs = (0..n)
            .map(|_| Env::new(scenario.clone()))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            envs,
            base_seed,
            episodes: vec![0; n],
        })
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    pub fn envs(&self) -> &[Env] {
        &self.envs
    }

    pub fn reset(&mut self) -> Result<Vec<Observation>, SimError> {
        let base = self.base_seed;
        self.episodes.iter_mut().for_each(|e| *e = 0);
        self.envs
            .par_iter_mut()
            .enumerate()
            .map(|(i, env)| env.reset(derive_seed(base, i as u64, 0)))
            .collect()
    }

    /// Starts every environment's episode stream again from `base_seed`, as a new `VecEnv`
    /// with that seed would, keeping the towns already built.
    pub fn reseed(&mut self, base_seed: u64) -> Result<Vec<Observation>, SimError> {
        self.base_seed = base_seed;
        self.reset()
    }

    /// Steps every environment with its action; `actions.len()` must equal `len()`.
    pub fn step(&mut self, actions: &[Action]) -> Result<Vec<VecStep>, SimError> {
        assert_eq!(actions.len(), self.envs.len(), "one action per environment");
        let base = self.base_seed;
        self.envs
            .par_iter_mut()
            .zip(self.episodes.par_iter_mut())
            .zip(actions.par_iter())
            .enumerate()
            .map(|(i, ((env, episode), &action))| {
                let mut result = env.step(action);
                let mut finished = None;
                if result.terminated || result.truncated {
                    let stats = env.stats().clone();
                    let town = Arc::clone(env.town());
                    *episode += 1;
                    let last = std::mem::replace(
                        &mut result.obs,
                        env.reset(derive_seed(base, i as u64, *episode))?,
                    );
                    finished = Some(FinishedEpisode { last, stats, town });
                }
                Ok(VecStep { result, finished })
            })
            .collect()
    }
}
