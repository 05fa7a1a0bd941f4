"""TorcsEnv over real headless TORCS: specs, resets, a full lap, batched instances, Gymnasium."""

import functools
import time

import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.envs import ParallelEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

import racer.envs  # noqa: F401  (registers racer/Torcs-v0)
from racer.envs import EndReason, RaceConfig, TorcsEnv
from racer.envs.reward import TERMS, RewardWeights
from racer.envs.simple_driver import SimpleDriver
from racer.transforms import EpisodeStats, build_transforms

from conftest import command

pytestmark = pytest.mark.torcs


def test_check_env_specs(port):
    env = TransformedEnv(TorcsEnv(port=port), EpisodeStats())
    try:
        check_env_specs(env)
    finally:
        env.close()


def test_reset_gives_the_same_standing_start(port):
    env = TorcsEnv(port=port)
    try:
        firsts = []
        for accel in (1.0, 0.3, 0.0):
            td = env.reset()
            firsts.append(td["scr"].clone())
            env.rollout(120, lambda td: td.update(command(accel=accel)), auto_reset=False, tensordict=td)
        for other in firsts[1:]:
            for name, value in other.items():
                torch.testing.assert_close(value, firsts[0][name], rtol=0, atol=0, msg=name)
        assert firsts[0]["curLapTime"].item() == pytest.approx(-0.982)
        assert firsts[0]["distRaced"].item() == 0.0
    finally:
        env.close()


def test_reward_weights_scale_each_term_and_the_reward_sums_them(port):
    env = TorcsEnv(port=port, reward_weights=RewardWeights(time=3.0, progress=0.0))
    try:
        td = env.rollout(100, lambda td: td.update(command(accel=1.0)))
    finally:
        env.close()
    terms, reward = td["next", "reward_terms"], td["next", "reward"]
    assert torch.allclose(terms[:, TERMS.index("time")], torch.tensor(-0.3))  # Eq. 3's -0.1 a tick, tripled
    assert (terms[:, TERMS.index("progress")] == 0).all() and (td["next", "scr", "distRaced"][-1] > 5).all()
    torch.testing.assert_close(reward.squeeze(-1), terms.sum(-1))


def test_simple_driver_completes_a_lap_and_the_race_ends(port):
    env = TransformedEnv(TorcsEnv(port=port, race=RaceConfig(laps=1)), EpisodeStats())
    try:
        td = env.rollout(9000, SimpleDriver(), break_when_any_done=True)
        again = env.reset()  # the next race of the race file, at the grid
    finally:
        env.close()
    laps = td["next", "lap_time"].flatten()
    done_at = laps.nonzero().flatten()
    assert len(done_at) == 1, "the simple driver did not complete its lap"
    lap = laps[done_at[0]].item()
    assert 60.0 < lap < 180.0
    assert td["next", "scr", "lastLapTime"][done_at[0]].item() == pytest.approx(lap)
    assert td["next", "scr", "distRaced"][done_at[0]].item() > 3500
    assert td["next", "reward"][done_at[0]].item() > 500  # the lap bonus of Eq. 4
    last = td["next"][-1]
    assert last["episode", "laps"].item() == 1
    assert last["episode", "best_lap_time"].item() == pytest.approx(lap)
    # the 1-lap race is over: a time limit, so truncated rather than terminated
    assert EndReason(last["end_reason"].item()) == EndReason.RACE_OVER
    assert last["truncated"].item() and not last["terminated"].item()
    assert again["scr", "curLapTime"].item() == pytest.approx(-0.982)


def test_two_instances_at_once(port):
    ports = [port, port + 1]
    env = ParallelEnv(2, [functools.partial(TorcsEnv, port=p) for p in ports], mp_start_method="fork")
    try:
        td = env.rollout(200, lambda td: td.update(command(accel=0.5, batch=(2,))))
    finally:
        env.close()
    assert td.batch_size == torch.Size([2, 200])
    dist = td["next", "scr", "distRaced"][:, -1, 0]
    assert torch.all(dist > 5.0), dist
    # same race, same commands: the two instances simulate identically
    torch.testing.assert_close(td["next", "scr", "speedX"][0], td["next", "scr", "speedX"][1])


def test_nan_action_is_refused_with_the_key(port):
    env = TorcsEnv(port=port)
    try:
        td = env.reset().update(command(steer=float("nan")))
        with pytest.raises(ValueError, match=r"'steer'.*non-finite"):
            env.step(td)
    finally:
        env.close()


def test_wrong_actions_are_refused_before_anything_is_sent(port):
    """Each bad shape or gear raises a ValueError naming the key, the shape or value and the spec, at once;
    TORCS never waits for a reply that does not come, and the next good step drives on."""
    env = TransformedEnv(TorcsEnv(port=port), build_transforms())
    try:
        td = env.reset()
        bad_actions = {
            (1,): r"'action' has shape \(1,\); the env's action spec is \(2,\)",
            (): r"'action' has shape \(\); the env's action spec is \(2,\)",
            (2, 2): r"'action' has shape \(2, 2\)",
            (3,): r"'action' has shape \(3,\)",
        }
        for shape, message in bad_actions.items():
            t0 = time.monotonic()
            with pytest.raises(ValueError, match=message):
                env.step(td.clone().set("action", torch.zeros(shape)))
            assert time.monotonic() - t0 < 0.5
        with pytest.raises(KeyError, match="raw fields"):
            env.step(td.empty().set("action", torch.zeros(2)))
        base = env.base_env
        raw = base.reset()
        for name, value, message in [
            ("accel", torch.zeros(0), r"\('command', 'accel'\) has shape \(0,\); the env's spec is \(1,\)"),
            ("gear", torch.tensor([12]), r"'gear'\) is 12; a gear is an integer in \[-1, 7\]"),
            ("gear", torch.tensor([-5]), r"'gear'\) is -5"),
            ("gear", torch.tensor([2.7]), r"'gear'\) is 2.7"),
        ]:
            bad = raw.clone().update(command(accel=0.5))
            bad["command", name] = value
            with pytest.raises(ValueError, match=message):
                base.step(bad)
        out = base.step(raw.clone().update(command(accel=0.5)))["next"]
        assert out["stale_ticks"].item() == 0 and out["end_reason"].item() == 0
    finally:
        env.close()


def test_every_forward_gear_engages(port):
    """car1-ow1 has 7 forward ratios: gear 7 is engaged as the standard server does (not clamped to 6)."""
    env = TorcsEnv(port=port)
    try:
        td = env.reset()
        for _ in range(80):  # gears engage from the green light, about tick 50
            td = env.step(td.update(command(accel=0.3, gear=7)))["next"]
        assert td["scr", "gear"].item() == 7
    finally:
        env.close()


def test_gymnasium_adapter(port):
    env = gym.make("racer/Torcs-v0", port=port)
    try:
        obs, info = env.reset()
        assert obs["track"].shape == (19,) and info["end_reason"] == "NONE"
        action = {"accel": np.array([1.0]), "brake": np.array([0.0]), "steer": np.array([0.0]),
                  "clutch": np.array([0.0]), "gear": 1}  # fmt: skip
        for _ in range(100):
            obs, reward, terminated, truncated, info = env.step(action)
        assert obs["distRaced"][0] > 0 and not terminated and not truncated
        assert isinstance(reward, float)
    finally:
        env.close()


def test_failure_terminates_and_reports_why(port):
    env = TorcsEnv(port=port)
    try:
        # full throttle and full left lock: the car leaves the track or spins out
        td = env.rollout(3000, lambda td: td.update(command(accel=1.0, steer=1.0)), break_when_any_done=True)
    finally:
        env.close()
    reason = EndReason(td["next", "end_reason"][-1].item())
    assert reason in (EndReason.OFF_TRACK, EndReason.REVERSED, EndReason.STUCK)
    assert td["next", "terminated"][-1].item() and not td["next", "truncated"][-1].item()


def test_batched_env_resets_lanes_independently(port):
    env = TorcsEnv(port=port, num_envs=2)
    try:
        check_env_specs(env)
        assert env.batch_size == torch.Size([2])
        # lane 1 follows the simple driver; lane 0 overrides it with full throttle and
        # full left lock, and fails early
        driver = SimpleDriver()

        def policy(td):
            td = driver(td)
            td["command", "steer"][0] = 1.0
            td["command", "accel"][0] = 1.0
            return td

        td = env.rollout(700, policy, break_when_any_done=False)
    finally:
        env.close()
    done = td["next", "done"][..., 0]
    assert done[0].any(), "lane 0 should have ended an episode"
    first_end = int(done[0].nonzero()[0])
    # after lane 0's end, its next step starts again from the grid ...
    assert td["scr", "curLapTime"][0, first_end + 1].item() == pytest.approx(-0.982)
    # ... while lane 1 drove on, untouched by lane 0's reset
    assert not done[1].any()
    dist = td["next", "scr", "distRaced"][1, :, 0]
    assert torch.all(dist[1:] >= dist[:-1]) and dist[-1] > 10


def test_a_lead_in_starts_each_episode_at_a_seeded_distance_along_the_lap(port):
    from racer.envs import TerminationConfig

    env = TorcsEnv(port=port, lead_in=(150.0, 300.0), termination=TerminationConfig(max_ticks=20))
    try:
        env.set_seed(7)
        starts = []
        for _ in range(3):
            td = env.reset()
            starts.append(td["scr", "distRaced"].item())
            assert 50.0 < td["scr", "speedX"].item() < 70.0 and abs(td["scr", "trackPos"].item()) < 0.5  # at 60 km/h
            out = env.rollout(50, lambda td: td.update(command(accel=0.3)), auto_reset=False, tensordict=td)
            assert out.shape == (20,) and out["next", "truncated"][-1].item()  # the episode's ticks count from there
            assert abs(out["next", "reward"][0].item()) < 5.0  # no reward for the lead-in's metres
        env.set_seed(7)
        again = env.reset()["scr", "distRaced"].item()
    finally:
        env.close()
    assert all(150.0 <= s < 301.0 for s in starts) and len(set(starts)) == 3, starts
    assert again == starts[0]  # the draw is seeded and TORCS's physics deterministic


def test_action_repeat_holds_each_command_for_its_ticks_as_hold_command_does_tick_by_tick(port):
    from racer.envs import TerminationConfig
    from racer.keys import SENT
    from racer.transforms.hold_command import HoldCommand

    def weave(td):  # a command that changes with every tick's sensors
        steer = 0.05 * torch.sin(td["scr", "distRaced"] / 2.0).item()
        return td.update(command(accel=0.6, steer=steer))

    limit = TerminationConfig(max_ticks=202)  # about 150 ticks after the start signal
    repeated = TorcsEnv(port=port, action_repeat=4, termination=limit)
    held = TransformedEnv(TorcsEnv(port=port + 1, termination=limit), HoldCommand(4))
    try:
        steps = repeated.rollout(300, weave)
        ticks = held.rollout(300, weave)
    finally:
        repeated.close()
        held.close()
    assert steps.shape == (51,) and ticks.shape == (202,)  # 50 steps of 4 ticks, then the limit after 2 more
    assert steps["next", "truncated"][-1].item() and ticks["next", "truncated"][-1].item()
    steer = ticks["next", SENT][:, 2]
    assert (steer[:200].reshape(50, 4) == steer[:200:4, None]).all() and steer[::4].unique().numel() > 20
    for a, b in ((steps[-1], ticks[-1]), (steps[40], ticks[163])):  # the same race, tick for tick
        torch.testing.assert_close(a["next", "scr"].to_dict(), b["next", "scr"].to_dict(), rtol=0, atol=0)
    reward = ticks["next", "reward"].squeeze(-1)
    sums = torch.cat([reward[:200].reshape(50, 4).sum(1), reward[200:].sum(0, keepdim=True)])
    torch.testing.assert_close(steps["next", "reward"].squeeze(-1), sums, rtol=1e-5, atol=1e-5)
    assert (steps["next", "scr", "distRaced"][-1] > 10).all()


def test_lead_in_settings_are_refused_by_name():
    from racer.envs import TorcsEnvConfig

    for bad, message in (({"lead_in": (300.0, 100.0)}, r"env.lead_in=\[300.0, 100.0\]"),
                         ({"lead_in": (0.0, 100.0), "lead_in_speed": 0.0}, "env.lead_in_speed=0.0"),
                         ({"action_repeat": 0}, "env.action_repeat=0"),
                         ({"action_repeat": 2, "race": RaceConfig(racers=2)}, "env.action_repeat=2 with race.racers=2"),
                         ):  # fmt: skip
        with pytest.raises(ValueError, match=message):
            TorcsEnvConfig(**bad).validate()
