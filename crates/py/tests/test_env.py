"""The `wayguard` Gymnasium environment: Gymnasium's own checker for every observation mode,
reproducible seeded resets, bad arguments refused by name, and rollouts that agree exactly
with the Rust `wayguard sim run` for the same seeds and actions."""

import json
import os
import pickle
import shutil
import subprocess
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import wayguard

SMALL = (32, 64)  # (height, width): the image modes at a size that renders fast


@pytest.mark.parametrize("obs", wayguard.OBSERVATIONS)
def test_gymnasiums_checker_passes_for_every_observation(obs):
    size = SMALL if obs in ("camera", "semantic") else None
    env = gym.make("wayguard/SignalizedCrossing-v0", obs=obs, size=size, render_mode="rgb_array")
    env = env.unwrapped
    check_env(env, skip_render_check=False)
    o, _ = env.reset(seed=3)
    assert env.observation_space.contains(o)
    frame = env.render()
    assert frame.shape == (32, 64, 3) if size else frame.ndim == 3


def rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    seen = [obs]
    rewards, costs = [], []
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        seen.append(obs)
        rewards.append(reward)
        costs.append(info["cost"])
        if terminated or truncated:
            break
    return seen, rewards, costs


def test_a_seeded_reset_repeats_the_episode_exactly():
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 4, size=200).tolist()
    a = rollout(wayguard.make("mixed", obs="vector-map"), 11, actions)
    b = rollout(wayguard.make("mixed", obs="vector-map"), 11, actions)
    assert a[1] == b[1] and a[2] == b[2]
    assert all(np.array_equal(x, y) for x, y in zip(a[0], b[0]))
    c = rollout(wayguard.make("mixed", obs="vector-map"), 12, actions)
    assert not all(np.array_equal(x, y) for x, y in zip(a[0], c[0]))


def test_bad_arguments_are_refused_by_name():
    for kwargs, needle in [
        (dict(scenario="moon-base"), "moon-base"),
        (dict(obs="lidar"), "lidar"),
        (dict(obs="camera", size=(4, 4)), "4x4"),
        (dict(obs="camera", size="big"), "size"),
        (dict(render_mode="human"), "human"),
        (dict(shield="lidar-shield"), "lidar-shield"),
        (dict(shield="gt", shield_preset="loose"), "loose"),
    ]:
        with pytest.raises(ValueError, match=needle):
            wayguard.WayguardEnv(**kwargs)
    env = wayguard.make("mixed", seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(7)


def test_registered_ids_and_pickled_copies_make_the_same_environment():
    env = gym.make("wayguard/SignalizedCrossing-v0")
    first, _ = env.reset(seed=5)
    copy = pickle.loads(pickle.dumps(env.unwrapped))
    again, _ = copy.reset(seed=5)
    assert np.array_equal(first, again)
    assert {f"wayguard/{''.join(w.capitalize() for w in s.split('-'))}-v0"
            for s in wayguard.scenario_names()} <= set(gym.registry)


def wayguard_binary():
    for candidate in [
        os.environ.get("WAYGUARD"),
        os.path.join(os.environ.get("CARGO_TARGET_DIR", ""), "release", "wayguard"),
        Path(__file__).resolve().parents[3] / "target" / "release" / "wayguard",
    ]:
        if candidate and os.access(candidate, os.X_OK):
            return str(candidate)
    return shutil.which("wayguard")


@pytest.mark.parametrize(
    "policy,action,shield", [("straight", 0, "off"), ("stop", 3, "off"), ("straight", 0, "gt")]
)
def test_rollouts_agree_with_the_rust_sim_run(tmp_path, policy, action, shield):
    binary = wayguard_binary()
    if binary is None:
        pytest.skip("no wayguard binary (set WAYGUARD, or build it: cargo build --release)")
    seed, episodes = 4, 6
    per_episode = tmp_path / "episodes.jsonl"
    subprocess.run(
        [binary, "sim", "run", "--json", "--scenario", "mixed", "--episodes", str(episodes),
         "--seed", str(seed), "--policy", policy, "--per-episode", str(per_episode),
         "--shield", shield],
        check=True, capture_output=True,
    )
    rust = [json.loads(line)["stats"] for line in per_episode.read_text().splitlines()]
    env = wayguard.make("mixed", shield=shield)
    steps, overrides = 0, 0
    for e, stats in enumerate(rust):
        env.reset(seed=seed) if e == 0 else env.reset()
        reward = cost = 0.0
        n, outcome = 0, None
        while True:
            _, r, terminated, truncated, info = env.step(action)
            if shield == "gt":
                overrides += info["shield"]["overridden"]
                assert info["shield"]["proposed"] == action
                assert info["shield"]["overridden"] == (info["shield"]["reason"] is not None)
            reward += r
            cost += info["cost"]
            n += 1
            if terminated or truncated:
                outcome = info["outcome"]
                break
        assert n == stats["steps"], (e, n, stats["steps"])
        assert reward == pytest.approx(stats["reward"], abs=1e-9)
        assert cost == pytest.approx(stats["cost"], abs=1e-9)
        assert (outcome or "").replace("_", "") == str(stats["outcome"]).lower()
        steps += n
    # With STOP every episode runs to its timeout, so that comparison covers a long rollout.
    if policy == "stop":
        assert steps >= 1000, steps
    # Walking straight ahead is overridden now and then: the comparison covers the shield.
    if shield == "gt":
        assert overrides > 0


def test_the_vector_environment_steps_the_same_episodes_as_single_environments():
    seed, n = 6, 3
    env = wayguard.make_vec("mixed", num_envs=n, obs="vector-map", seed=seed)
    assert env.observation_space.shape == (n, 58)
    obs, _ = env.reset(seed=seed)
    assert env.observation_space.contains(obs)
    rng = np.random.default_rng(1)
    taken = [[] for _ in range(n)]  # each environment's actions since its episode began
    finished = [[] for _ in range(n)]
    for _ in range(1500):
        actions = rng.integers(0, 4, size=n)
        obs, rewards, terminated, truncated, info = env.step(actions)
        assert obs.shape == (n, 58) and rewards.shape == (n,) and info["cost"].shape == (n,)
        for i in range(n):
            taken[i].append(int(actions[i]))
        for i in np.flatnonzero(info.get("_episode", np.zeros(n, bool))):
            assert terminated[i] or truncated[i]
            assert info["final_obs"][i].shape == (58,)
            e = info["episode"]
            totals = (e["return"][i], e["cost"][i], e["length"][i], e["success"][i])
            finished[i].append((taken[i], totals))
            taken[i] = []
    assert sum(map(len, finished)) >= n, [len(f) for f in finished]
    for i, episodes in enumerate(finished):
        for k, (actions, (ret, cost, length, success)) in enumerate(episodes):
            single = wayguard.Sim("mixed", "vector-map")
            single.reset(wayguard.training_episode_seed(seed, i, k))
            total = [0.0, 0.0]
            for t, a in enumerate(actions):
                _, r, term, trunc, step_info = single.step(a)
                total[0] += r
                total[1] += step_info["cost"]
                assert (term or trunc) == (t == len(actions) - 1), (i, k, t)
            assert total[0] == pytest.approx(ret, abs=1e-9)
            assert total[1] == pytest.approx(cost, abs=1e-9)
            assert (len(actions), step_info["success"]) == (length, success)
    with pytest.raises(ValueError, match="camera"):
        wayguard.make_vec(obs="camera")
    with pytest.raises(ValueError, match="actions"):
        env.step([0])


def test_image_observations_vectorise_with_gymnasiums_async_vector_env():
    make = lambda: wayguard.WayguardEnv("mixed", obs="semantic", size=SMALL)  # noqa: E731
    envs = gym.vector.AsyncVectorEnv([make, make])
    try:
        obs, _ = envs.reset(seed=2)
        assert obs["semantic"].shape == (2, 32, 64) and obs["vector"].shape == (2, 50)
        obs, rewards, *_ = envs.step(np.array([0, 3]))
        assert obs["semantic"].dtype == np.uint8 and rewards.shape == (2,)
    finally:
        envs.close()
