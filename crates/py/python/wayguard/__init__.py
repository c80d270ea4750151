"""wayguard's pedestrian-world simulator as a Gymnasium environment.

A blind pedestrian walks a route through a town with signalised and unsignalised crossings,
traffic and other walkers; each step is one decision (0 FORWARD, 1 LEFT, 2 RIGHT, 3 STOP).
The reward is wayguard's (progress, goal, penalties); the safety cost of each step is in
``info["cost"]`` with its components, as OmniSafe's Safety-Gymnasium wrapper exposes cost, and
the surrogate safety measures (TTC / PET conflicts) beside it.

    import gymnasium as gym
    import wayguard
    env = wayguard.make("mixed", obs="vector")          # or gym.make("wayguard/Mixed-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(0)

Observations: ``vector`` (the 50-number state wayguard's policies read), ``vector-map`` (with
the navigation map's 8 clearance rays), ``semantic`` and ``camera`` (a ``Dict`` of the vector
state and the head camera's Cityscapes train ids, or RGB, at ``size=(height, width)``).
``make_vec`` steps N environments of the vector states together in Rust threads.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ._wayguard import (
    OBSERVATIONS,
    Sim,
    VecSim,
    episode_seed,
    scenario_names,
    training_episode_seed,
)

__all__ = [
    "WayguardEnv",
    "WayguardVectorEnv",
    "make",
    "make_vec",
    "episode_seed",
    "scenario_names",
    "training_episode_seed",
    "OBSERVATIONS",
]

#: The actions, in the order of the discrete action's values.
ACTIONS = ("forward", "left", "right", "stop")


def _vector_space(dim):
    # Every feature is scaled into [-1, 1] but the walking speed (index 5: speed over the
    # person's walking speed, 1 when walking), which is bounded by 2 to leave room.
    high = np.ones(dim, dtype=np.float32)
    high[5] = 2.0
    return spaces.Box(-high, high, dtype=np.float32)


class WayguardEnv(gym.Env):
    """One simulator environment of a scenario preset (see ``scenario_names()``). With
    ``shield="gt"`` every action is first judged by wayguard's action shield on the
    simulator's exact futures (thresholds ``shield_preset``: ``tuned`` or ``spec``): the
    executed action is the shield's, and ``info["shield"]`` says what it did and why."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        scenario="mixed",
        obs="vector",
        size=None,
        render_mode=None,
        shield="off",
        shield_preset="tuned",
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: unknown mode {render_mode!r}; known: 'rgb_array'")
        if size is None:
            width = height = None
        else:
            try:
                height, width = (int(v) for v in size)
            except (TypeError, ValueError):
                raise ValueError(f"size: {size!r} is not a (height, width) pair") from None
        self._args = dict(
            scenario=scenario,
            obs=obs,
            size=size,
            render_mode=render_mode,
            shield=shield,
            shield_preset=shield_preset,
        )
        self._sim = Sim(scenario, obs, width, height, shield, shield_preset)
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(len(ACTIONS))
        vector = _vector_space(self._sim.vector_dim)
        width, height = self._sim.image_size
        if obs == "camera":
            image = spaces.Box(0, 255, shape=(height, width, 3), dtype=np.uint8)
            self.observation_space = spaces.Dict({"rgb": image, "vector": vector})
        elif obs == "semantic":
            # Cityscapes train ids 0-18, 255 for pixels outside the 19 classes.
            image = spaces.Box(0, 255, shape=(height, width), dtype=np.uint8)
            self.observation_space = spaces.Dict({"semantic": image, "vector": vector})
        else:
            self.observation_space = vector
        self._episodes = 0

    def _observation(self, parts):
        vector = np.frombuffer(parts["vector"], dtype="<f4")
        obs = self._args["obs"]
        if obs not in ("camera", "semantic"):
            return vector
        width, height = self._sim.image_size
        image = np.frombuffer(parts["image"], dtype=np.uint8)
        if obs == "camera":
            return {"rgb": image.reshape(height, width, 3), "vector": vector}
        return {"semantic": image.reshape(height, width), "vector": vector}

    def reset(self, *, seed=None, options=None):
        """Starts an episode. With ``seed`` it is that seed's episode (reproducible); without,
        the next episode of the stream that the last seed began (episode e of seed s is
        ``episode_seed(s, e)``, as ``wayguard sim run --seed s`` numbers them; the attribute
        ``episode_seed`` is the current one's)."""
        super().reset(seed=seed)
        if seed is not None:
            self._base_seed = int(seed)
            self._episodes = 0
        elif not hasattr(self, "_base_seed"):
            self._base_seed = int(self.np_random.integers(0, 2**63))
            self._episodes = 0
        self.episode_seed = episode_seed(self._base_seed, self._episodes)
        self._episodes += 1
        parts, info = self._sim.reset(self.episode_seed)
        return self._observation(parts), info

    def step(self, action):
        parts, reward, terminated, truncated, info = self._sim.step(int(action))
        return self._observation(parts), reward, terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        width, height = self._sim.image_size
        rgb = np.frombuffer(self._sim.camera_rgb(), dtype=np.uint8)
        return rgb.reshape(height, width, 3)

    # Picklable by name (what Ray's registry and AsyncVectorEnv need): the copy is a new
    # environment of the same arguments; the episode in progress is not carried over.
    def __getstate__(self):
        return self._args

    def __setstate__(self, args):
        self.__init__(**args)


def make(scenario="mixed", seed=None, obs="vector", size=None, render_mode=None, shield="off"):
    """A ``WayguardEnv``; with ``seed`` it is already reset to that seed's first episode."""
    env = WayguardEnv(scenario=scenario, obs=obs, size=size, render_mode=render_mode, shield=shield)
    if seed is not None:
        env.reset(seed=seed)
    return env


class WayguardVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` environments of a scenario on the vector state (``vector`` or
    ``vector-map``), stepped together in Rust threads with the interpreter released. An episode
    that ends is reset in the same step (``AutoresetMode.SAME_STEP``): the returned
    observation is the new episode's first, and ``info["final_obs"]`` / ``info["_final_obs"]``
    hold the last one; ``info["episode"]`` (masked by ``info["_episode"]``) holds the finished
    episodes' return, cost, length and success. ``info["cost"]`` is each step's safety cost.
    Environment i's k-th episode after ``reset(seed=s)`` is ``training_episode_seed(s, i, k)``,
    the one ``wayguard train policy --seed s`` gives its i-th environment, whatever the number
    of threads."""

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(self, scenario="mixed", num_envs=8, obs="vector", seed=0):
        self._args = dict(scenario=scenario, num_envs=num_envs, obs=obs, seed=seed)
        self._sim = VecSim(scenario, int(num_envs), int(seed), obs)
        self.num_envs = int(num_envs)
        self.single_observation_space = _vector_space(self._sim.vector_dim)
        self.single_action_space = spaces.Discrete(len(ACTIONS))
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, self.num_envs
        )
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self._seed = int(seed)

    def _rows(self, data):
        return np.frombuffer(data, dtype="<f4").reshape(self.num_envs, -1)

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._seed = int(seed)
        return self._rows(self._sim.reset(self._seed)), {}

    def step(self, actions):
        actions = np.asarray(actions).reshape(-1)
        if actions.shape != (self.num_envs,):
            raise ValueError(f"actions: {actions.size} given for {self.num_envs} environments")
        actions = [int(a) for a in actions]
        data, rewards, costs, terminated, truncated, finished = self._sim.step(actions)
        info = {"cost": np.asarray(costs)}
        ended = np.array([f is not None for f in finished])
        if ended.any():
            final_obs = np.empty(self.num_envs, dtype=object)
            names = ("return", "cost", "length", "success")
            episode = {k: np.zeros(self.num_envs) for k in names}
            episode["success"] = episode["success"].astype(bool)
            for i, f in enumerate(finished):
                if f is not None:
                    final_obs[i] = np.frombuffer(f[0], dtype="<f4")
                    for k, v in zip(names, f[1:]):
                        episode[k][i] = v
            info.update(final_obs=final_obs, _final_obs=ended, episode=episode, _episode=ended)
        return (
            self._rows(data),
            np.asarray(rewards),
            np.asarray(terminated),
            np.asarray(truncated),
            info,
        )

    def __getstate__(self):
        return self._args

    def __setstate__(self, args):
        self.__init__(**args)


def make_vec(scenario="mixed", num_envs=8, obs="vector", seed=0):
    """A ``WayguardVectorEnv`` of ``num_envs`` environments, reset to ``seed``'s episodes."""
    env = WayguardVectorEnv(scenario=scenario, num_envs=num_envs, obs=obs, seed=seed)
    env.reset(seed=seed)
    return env


def _registered_id(scenario):
    return "wayguard/" + "".join(w.capitalize() for w in scenario.split("-")) + "-v0"


for _scenario in scenario_names():
    gym.register(
        id=_registered_id(_scenario),
        entry_point="wayguard:WayguardEnv",
        kwargs={"scenario": _scenario},
    )
