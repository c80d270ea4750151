//! The environments the agents learn in: a vectorised interface over N copies, with automatic
//! reset, the final observation of a truncated episode (so its value can be bootstrapped, as
//! Stable-Baselines3 does for time limits) and a hook through which the action shield filters
//! the policy's logits before an action is sampled.

/// What one environment did in one step.
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    /// The observation to act on next (after an automatic reset, the new episode's first).
    pub obs: Vec<f32>,
    pub reward: f64,
    /// The CMDP safety cost of this step.
    pub cost: f64,
    /// The episode ended in a terminal state (its future value is 0).
    pub terminated: bool,
    /// The episode was cut off (time limit); its future value is bootstrapped from `final_obs`.
    pub truncated: bool,
    /// The last observation of the episode that just ended.
    pub final_obs: Option<Vec<f32>>,
    pub episode: Option<EpisodeEnd>,
}

/// Totals of a finished episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeEnd {
    pub reward: f64,
    pub cost: f64,
    pub length: u32,
    pub success: bool,
}

/// How the shield changed one decision's logits: `offset[a]` is added to the policy's logit
/// of action `a` (a large negative number masks it, as MaskablePPO does), so that the update
/// recomputes exactly the distribution the action was sampled from.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LogitFilter {
    pub offset: Vec<f32>,
    /// The action the shield drew from the filtered distribution (its own step 4, with a
    /// uniform number from the rollout's generator), so that the shield's hysteresis knows
    /// what was executed; `None`: the rollout samples.
    pub action: Option<usize>,
    /// The shield changed the action the policy's own draw would have given.
    pub overridden: bool,
}

/// Logit offset that masks an action: exp(-1e9) is 0 in f32, and finite, so no NaN can arise
/// in the log-softmax.
pub const MASKED: f32 = -1e9;

pub trait VecEnvironment {
    fn num_envs(&self) -> usize;
    fn obs_dim(&self) -> usize;
    fn num_actions(&self) -> usize;
    /// The current observation of every environment.
    fn observe(&mut self) -> Result<Vec<Vec<f32>>, crate::RlError>;
    /// Steps every environment with its action; finished episodes restart by themselves.
    fn step(&mut self, actions: &[usize]) -> Result<Vec<Transition>, crate::RlError>;
    /// The shield's filter of each environment's logits for the current state (`None`: no
    /// shield, the policy acts alone).
    fn filter(
        &mut self,
        _logits: &[Vec<f32>],
        _rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Option<Vec<LogitFilter>>, crate::RlError> {
        Ok(None)
    }
}
