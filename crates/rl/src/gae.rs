//! Generalised advantage estimation (Schulman et al. 2016), in the form of CleanRL's `ppo.py`
//! with Stable-Baselines3's handling of time limits: the value after a step is 0 when the
//! episode terminated, the value of the episode's final observation when it was truncated, and
//! the value of the next observation otherwise.

/// Advantages and returns (advantage + value) for a rollout of `steps` x `envs` transitions,
/// all slices time-major (`t * envs + e`). `next_values[i]` is the value to bootstrap from
/// after transition `i` (see the module doc); `ends[i]` says an episode ended there, which
/// cuts the advantage's recursion.
pub fn advantages(
    rewards: &[f32],
    values: &[f32],
    next_values: &[f32],
    ends: &[bool],
    envs: usize,
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = rewards.len();
    debug_assert!(values.len() == n && next_values.len() == n && ends.len() == n);
    let mut adv = vec![0.0f32; n];
    let mut running = vec![0.0f32; envs];
    for i in (0..n).rev() {
        let e = i % envs;
        let delta = rewards[i] + gamma * next_values[i] - values[i];
        let carry = if ends[i] { 0.0 } else { running[e] };
        running[e] = delta + gamma * lambda * carry;
        adv[i] = running[e];
    }
    let returns = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, returns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_hand_computed_values() {
        // One environment, three steps, the episode ends at the second step (terminated).
        let (g, l) = (0.9f32, 0.5f32);
        let rewards = [1.0, 2.0, 3.0];
        let values = [0.5, 1.0, 1.5];
        let next_values = [1.0, 0.0, 2.0];
        let ends = [false, true, false];
        let (adv, ret) = advantages(&rewards, &values, &next_values, &ends, 1, g, l);
        let d2 = 3.0 + g * 2.0 - 1.5;
        let d1 = 2.0 + 0.0 - 1.0;
        let d0 = 1.0 + g * 1.0 - 0.5;
        let want = [d0 + g * l * d1, d1, d2];
        for (a, w) in adv.iter().zip(want) {
            assert!((a - w).abs() < 1e-6, "{adv:?} {want:?}");
        }
        for i in 0..3 {
            assert!((ret[i] - (adv[i] + values[i])).abs() < 1e-6);
        }
    }

    #[test]
    fn environments_are_independent_and_lambda_one_gives_discounted_returns() {
        // Two environments interleaved; with lambda = 1 and no ends the advantage plus value
        // is the discounted return bootstrapped from the last next value.
        let g = 0.5f32;
        let rewards = [1.0, 10.0, 1.0, 10.0];
        let values = [0.0, 0.0, 0.0, 0.0];
        let next_values = [0.0, 0.0, 4.0, 8.0];
        let ends = [false; 4];
        let (_, ret) = advantages(&rewards, &values, &next_values, &ends, 2, g, 1.0);
        assert!(
            (ret[0] - (1.0 + g * (1.0 + g * 4.0))).abs() < 1e-6,
            "{ret:?}"
        );
        assert!(
            (ret[1] - (10.0 + g * (10.0 + g * 8.0))).abs() < 1e-6,
            "{ret:?}"
        );
        assert!((ret[2] - 3.0).abs() < 1e-6);
        assert!((ret[3] - 14.0).abs() < 1e-6);
    }
}
