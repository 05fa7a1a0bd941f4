"""racer/TorcsDrive-v0 over real headless TORCS: Gymnasium's and SB3's checkers, a short SB3 SAC run, the
vectorised env, and the errors a user meets."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import racer.envs  # noqa: F401  (registers the envs)
import racer.task
from racer.transforms.observation import ObservationLayout

pytestmark = pytest.mark.torcs


def test_the_drive_env_passes_gymnasiums_and_sb3s_checkers(port):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("racer/TorcsDrive-v0", port=port, timeout_us=0)
    try:
        assert env.observation_space.shape == (32,) and env.action_space.shape == (2,)
        low, high = ObservationLayout().bounds()
        assert np.array_equal(env.observation_space.low, low) and env.observation_space.high[0] == 1.0
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped, skip_render_check=True)
            sb3_check_env(env.unwrapped, warn=True)
        # the only complaints are the honestly unbounded speeds and wheel spins
        assert all("infinity" in str(w.message) for w in caught), [str(w.message) for w in caught]
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs) and info["end_reason"] == "NONE"
        prev_steer = []
        for _ in range(100):
            obs, reward, terminated, truncated, info = env.step(np.array([0.0, 1.0], dtype=np.float32))
            prev_steer.append(obs[31])
        assert np.std(prev_steer) > 0.05  # training mode: the previous steer carries sigma 0.15 of noise
        assert obs[19] > 0.1 and isinstance(reward, float) and not (terminated or truncated)  # speedX / 300
        assert set(info) == {"end_reason", "lap_time", "stale_ticks", "distance", "laps", "best_lap_time",
                             "episode_stale_ticks"}  # fmt: skip
        assert 1.0 < info["distance"] < 100.0  # m: 2 s at full throttle from the grid
        with pytest.raises(ValueError, match=r"shape \(3,\).*\(2,\)"):
            env.step(np.zeros(3, dtype=np.float32))
        with pytest.raises(ValueError, match="not finite"):
            env.step(np.array([np.nan, 0.0], dtype=np.float32))
    finally:
        env.close()


def test_stage_2_and_keyword_errors(port):
    env = gym.make("racer/TorcsDrive-v0", port=port, timeout_us=0,
                   transforms={"stage": 2, "opponent_encoding": "log", "opponent_motion": True, "steer_noise": 0.0},
                   race={"opponents": [{"module": "inferno", "index": 1}], "grid": [2]})  # fmt: skip
    try:
        obs, _ = env.reset()
        assert obs.shape == (104,) and env.observation_space.contains(obs) and not obs[68:].any()
        prev_steer, closing = [], []
        for _ in range(250):
            obs, *_ = env.step(np.array([0.0, 0.0], dtype=np.float32))
            assert env.observation_space.contains(obs)
            prev_steer.append(obs[31])
            closing.append(obs[68:][obs[32:68].argmax()])  # the nearest car's sector
        assert np.ptp(prev_steer[:50]) < 1e-3  # steer_noise=0: no noise on the previous steer
        assert obs[32:68].max() > 0.0  # the robot one slot ahead is in range (0 would be nobody)
        assert min(closing) < -0.05  # it drives away from the car standing on the grid
    finally:
        env.close()
    with pytest.raises(TypeError, match=r"unknown keyword\(s\) \['prot'\]"):
        gym.make("racer/TorcsDrive-v0", prot=3001)


def test_sb3_sac_learns_on_real_torcs(port, tmp_path):
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import configure

    env = gym.make("racer/TorcsDrive-v0", port=port, timeout_us=0)
    try:
        model = SAC("MlpPolicy", env, learning_starts=100, batch_size=64, train_freq=1, seed=0, device="cpu")
        model.set_logger(configure(str(tmp_path / "sb3"), []))  # SB3's default makes a folder in /tmp per run
        model.learn(total_timesteps=400)
        assert model.num_timesteps == 400 and model._n_updates >= 250
        stored = model.replay_buffer.observations[: model.replay_buffer.pos, 0]
        assert stored.shape == (400, 32) and np.isfinite(stored).all() and stored[:, 19].max() > 0.0
        model.save(tmp_path / "sac")
        action, _ = SAC.load(tmp_path / "sac", device="cpu").predict(stored[-1], deterministic=True)
        assert env.action_space.contains(action)
    finally:
        env.close()


def test_async_vector_env_runs_one_torcs_per_sub_env(port):
    envs = racer.task.make_drive_vec(2, port=port, timeout_us=0)
    try:
        obs, infos = envs.reset(seed=0)
        assert obs.shape == (2, 32)
        assert [c.port for c in envs.get_attr("config")] == [port, port + 1]
        for _ in range(100):
            obs, rewards, terminated, truncated, infos = envs.step(np.tile([0.0, 1.0], (2, 1)).astype(np.float32))
        assert obs.shape == (2, 32) and rewards.shape == (2,) and (obs[:, 19] > 0.05).all()
    finally:
        envs.close()
