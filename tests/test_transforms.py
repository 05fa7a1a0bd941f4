"""Driving aids, observation vector and previous-steer noise on hand-made TensorDicts (no TORCS)."""

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from racer.transforms import AidsConfig, PrevSteerNoise, apply_aids, observation_vector, perturb_prev_steer
from racer.transforms.aids import SCR_RPM_PER_RPM, gear_box, traction_factor
from racer.transforms.mirror import mirror_action, mirror_labels, mirror_observation
from racer.transforms.observation import ObservationLayout, encode_opponents, opponent_distance


def raw(batch=(), **values):
    """Raw SCR fields with neutral defaults: a car at speed on the axis, gear 3 at 12,000 rpm."""
    fields = {
        "angle": [0.0], "curLapTime": [10.0], "damage": [0.0], "distFromStart": [1801.0], "distRaced": [1801.0],
        "fuel": [90.0], "gear": [3.0], "lastLapTime": [0.0], "opponents": [200.0] * 36, "racePos": [1.0],
        "rpm": [12000 * SCR_RPM_PER_RPM], "speedX": [150.0], "speedY": [0.0], "speedZ": [0.0],
        "track": [50.0] * 19, "trackPos": [0.0], "wheelSpinVel": [100.0] * 4, "z": [0.3], "focus": [-1.0] * 5,
    }  # fmt: skip
    fields.update(values)
    return TensorDict(
        {k: torch.tensor(v, dtype=torch.float32).expand(batch + (len(v),)).clone() for k, v in fields.items()},
        batch_size=batch,
    )


def test_eq1_accel_brake_split():
    cmd = apply_aids(torch.tensor([[0.2, 0.6], [0.0, -0.7], [0.0, 0.0]]), raw((3,)), AidsConfig())
    torch.testing.assert_close(cmd["accel"].flatten(), torch.tensor([0.6, 0.0, 0.0]))
    torch.testing.assert_close(cmd["brake"].flatten(), torch.tensor([0.0, 0.7, 0.0]))
    assert cmd["gear"].dtype == torch.int64 and cmd["accel"].shape == (3, 1)


def test_eq2_traction_control_hand_computed():
    cfg = AidsConfig()
    # rear 2 x 30, front 2 x 25: sigma = 10 > 5 -> kappa = 5/10 = 0.5
    spin = np.array([[25.0, 25.0, 30.0, 30.0]], dtype=np.float32)
    assert traction_factor(spin, cfg).item() == pytest.approx(0.5)
    # sigma = 200: 5/200 = 0.025, floored at 0.1
    assert traction_factor(np.array([[0.0, 0.0, 100.0, 100.0]], dtype=np.float32), cfg).item() == pytest.approx(0.1)
    # sigma = 4 <= 5: no intervention
    assert traction_factor(np.array([[10.0, 10.0, 12.0, 12.0]], dtype=np.float32), cfg).item() == 1.0
    cmd = apply_aids(torch.tensor([0.0, 0.8]), raw(wheelSpinVel=[25.0, 25.0, 30.0, 30.0]), cfg)
    assert cmd["accel"].item() == pytest.approx(0.4)


def test_traction_control_reads_the_driven_wheels():
    spin = np.array([[30.0, 30.0, 25.0, 25.0]], dtype=np.float32)  # the front pair spins 10 rad/s faster
    assert traction_factor(spin, AidsConfig()).item() == 1.0  # a rear-driven car: the front wheels are free
    assert traction_factor(spin, AidsConfig(driven="front")).item() == pytest.approx(0.5)
    # all four driven: 410 rad/s of spin against 4 x 25 m/s / 0.25 m = 400 at the car's speed (90 km/h)
    four, fast = AidsConfig(driven="all", wheel_radius=0.25), [105.0, 105.0, 100.0, 100.0]
    assert traction_factor(np.array([fast]), four, np.array([[90.0]])).item() == pytest.approx(0.5)
    cmd = apply_aids(torch.tensor([0.0, 0.8]), raw(wheelSpinVel=fast, speedX=[90.0]), four)
    assert cmd["accel"].item() == pytest.approx(0.4)
    with pytest.raises(ValueError, match="driven='left'"):
        AidsConfig(driven="left")


def test_gearbox_in_true_rpm():
    cfg = AidsConfig()
    to_scr = lambda rpm: np.array([rpm * SCR_RPM_PER_RPM], dtype=np.float32)  # noqa: E731
    # 17,900 rpm reads 18,745 in the SCR field: above the 17,800 rpm upshift point
    assert gear_box(np.array([3.0]), to_scr(17900), cfg).item() == 4
    # 17,500 rpm reads 18,326: an unconverted comparison against 17,800 would shift here
    assert gear_box(np.array([3.0]), to_scr(17500), cfg).item() == 3
    assert gear_box(np.array([3.0]), to_scr(8900), cfg).item() == 2
    assert gear_box(np.array([6.0]), to_scr(19000), cfg).item() == 6  # top of the range
    assert gear_box(np.array([0.0]), to_scr(5000), cfg).item() == 1  # neutral at the start
    assert gear_box(np.array([1.0]), to_scr(5000), cfg).item() == 1
    narrow = AidsConfig(max_gear=4)
    assert gear_box(np.array([4.0]), to_scr(19000), narrow).item() == 4
    with pytest.raises(ValueError, match="downshift_rpm"):
        AidsConfig(upshift_rpm=8000, downshift_rpm=9000)


def test_launch_assist_steers_toward_the_axis():
    cfg = AidsConfig()
    left = raw(speedX=[10.0], curLapTime=[0.5], trackPos=[0.333])
    cmd = apply_aids(torch.tensor([0.7, 1.0]), left, cfg)
    assert cmd["steer"].item() == pytest.approx(-0.0999, abs=1e-3)  # right, toward the axis
    far_right = raw(speedX=[10.0], curLapTime=[0.5], trackPos=[-2.0])
    assert apply_aids(torch.tensor([0.0, 1.0]), far_right, cfg)["steer"].item() == pytest.approx(0.4)  # clipped
    fast = raw(speedX=[45.0], curLapTime=[0.5], trackPos=[0.333])
    assert apply_aids(torch.tensor([0.7, 1.0]), fast, cfg)["steer"].item() == pytest.approx(0.7)
    late = raw(speedX=[10.0], curLapTime=[30.0], trackPos=[0.333])
    assert apply_aids(torch.tensor([0.7, 1.0]), late, cfg)["steer"].item() == pytest.approx(0.7)


def test_abs_releases_a_locked_wheel_only_when_enabled():
    locked = raw(speedX=[100.0], wheelSpinVel=[0.0, 80.0, 84.0, 84.0])  # 100 km/h = 27.8 m/s; 84 rad/s x 0.33 = 27.7
    off = apply_aids(torch.tensor([0.0, -1.0]), locked, AidsConfig())
    on = apply_aids(torch.tensor([0.0, -1.0]), locked, AidsConfig(abs_enabled=True))
    rolling = apply_aids(torch.tensor([0.0, -1.0]), raw(speedX=[100.0], wheelSpinVel=[84.0] * 4), AidsConfig(abs_enabled=True))
    assert off["brake"].item() == 1.0 and on["brake"].item() == 0.5 and rolling["brake"].item() == 1.0


def test_observation_vector_index_by_index():
    scr = raw(
        track=[-1.0] + [100.0] * 17 + [400.0], speedX=[150.0], speedY=[-30.0], angle=[math.pi / 2], trackPos=[1.4],
        rpm=[25000.0], gear=[5.0], wheelSpinVel=[50.0, 50.0, 60.0, 60.0], distFromStart=[1801.0], curLapTime=[60.0],
    )  # fmt: skip
    obs = observation_vector(scr, torch.tensor([0.25]), track_length=3602.0)
    assert obs.shape == (32,) and obs.dtype == torch.float32
    assert obs[0] == 0.0 and obs[1] == 0.5 and obs[18] == 1.0  # -1 beam -> 0, 400 m clipped to 1
    assert obs[19] == 0.5 and obs[20] == pytest.approx(-0.1)
    assert obs[21] == pytest.approx(0.5) and obs[22] == 1.0  # trackPos clipped
    assert obs[23] == 1.0 and obs[24] == pytest.approx(5 / 7)  # rpm / 1e4 clipped
    torch.testing.assert_close(obs[25:29], torch.tensor([0.5, 0.5, 0.6, 0.6]))
    assert obs[29] == pytest.approx(0.5) and obs[30] == pytest.approx(0.5) and obs[31] == 0.25
    stage2 = observation_vector(raw(opponents=[20.0] + [200.0] * 35), torch.zeros(1), torch.tensor([3602.0]), stage=2)
    assert stage2.shape == (68,) and stage2[32] == pytest.approx(0.1) and stage2[67] == 1.0
    log = observation_vector(raw(opponents=[5.0, 6.0] + [200.0] * 34), torch.zeros(1), torch.tensor([3602.0]), stage=2,
                             opponent_encoding="log")  # fmt: skip
    assert log[32] == pytest.approx(1 - math.log(6) / math.log(201)) and log[67] == 0.0  # nobody there reads 0
    assert log[32] - log[33] > 5 * (6.0 - 5.0) / 200  # the near field spread: 5 m and 6 m apart by 0.03
    for encoding in ("linear", "log"):
        d = torch.tensor([0.0, 2.5, 6.0, 40.0, 200.0])
        torch.testing.assert_close(opponent_distance(encode_opponents(d, encoding), encoding), d, atol=1e-4, rtol=1e-5)
    with pytest.raises(ValueError, match="opponent_encoding='inverse'.*'linear', 'log'"):
        encode_opponents(d, "inverse")
    blind = observation_vector(scr, torch.tensor([0.25]), track_length=3602.0, lap_clock=False)
    assert blind[29] == 0.0 and blind[30] == 0.0 and torch.equal(blind[:29], obs[:29]) and blind[31] == obs[31]


def test_prev_steer_noise_training_only_and_same_code_offline():
    g = torch.Generator().manual_seed(0)
    obs = torch.zeros(10_000, 32)
    obs[:, 31] = 0.9
    noisy = perturb_prev_steer(obs, 0.15, generator=g)
    assert noisy[:, :31].eq(0).all()  # only index 31 moves
    assert noisy[:, 31].max() <= 1.0  # clipped
    assert (noisy[:, 31] - 0.9).std().item() == pytest.approx(0.15 * 0.82, rel=0.15)  # clipping trims the upper tail
    t = PrevSteerNoise(0.15)
    batch = TensorDict(observation=obs.clone(), batch_size=[10_000])
    t.eval()
    assert t(batch.clone())["observation"].equal(obs)
    t.train()
    out = t(batch.clone())["observation"]
    assert not out.equal(obs) and out[:, :31].eq(0).all()
    with pytest.raises(ValueError, match="sigma"):
        PrevSteerNoise(-0.1)


def test_aids_overrides_name_unknown_settings():
    assert AidsConfig().with_overrides(upshift_rpm=17000.0).upshift_rpm == 17000.0
    with pytest.raises(ValueError, match="upshift.*known"):
        AidsConfig().with_overrides(upshift=17000.0)


def test_opponent_motion_hand_computed():
    from racer.transforms import OpponentMotion, TransformsConfig
    from racer.protocol import TICK_SECONDS as STEP
    from racer.transforms.opponent_motion import MOTION_SCALE, sector_closing

    far = [200.0] * 36
    before, now = list(far), list(far)
    before[18], now[18] = 20.0, 19.8  # straight ahead, 0.2 m nearer in a step: closing at 10 m/s
    before[5], now[6] = 10.0, 10.1  # behind, moved one sector over and 0.1 m away: -5 m/s
    before[30], now[30] = 40.0, 30.0  # 10 m in a step: another car, reads 0
    now[33] = 15.0  # first sight: 0
    closing = sector_closing(torch.tensor(before, dtype=torch.float64), torch.tensor(now, dtype=torch.float64))
    expected = torch.zeros(36)
    expected[18], expected[6] = 0.2 / STEP, -0.1 / STEP
    torch.testing.assert_close(closing, expected, atol=1e-4, rtol=0)
    t = OpponentMotion()
    td = TensorDict({"scr": raw(opponents=before), "observation": torch.zeros(68)}, batch_size=())
    reset = t._reset(td, td.clone())
    assert reset["observation"].shape == (104,) and reset["observation"][68:].eq(0).all()  # a reset starts over
    step = t._step(td, TensorDict({"scr": raw(opponents=now), "observation": torch.zeros(68)}, batch_size=()))
    torch.testing.assert_close(step["observation"][68:], (expected / MOTION_SCALE).clamp(-1, 1), atol=1e-5, rtol=0)
    assert step["observation"][68 + 18] == pytest.approx(0.5, abs=1e-4)
    cfg = TransformsConfig(stage=2, opponent_motion=True)
    layout = cfg.observation
    assert layout.size == 104 == len(layout.names())
    low, high = layout.bounds()
    assert low[68:].min() == -1.0 and high[68:].max() == 1.0 and layout.names()[68] == "closing[0]"
    with pytest.raises(ValueError, match="opponent_motion=true at stage 1.*transforms.stage=2"):
        TransformsConfig(opponent_motion=True)


def test_the_mirrored_observation_is_the_observation_of_the_mirrored_state():
    """A hand-made state and its reflection by hand: beams and sectors reversed, wheels swapped left for right,
    the signs of speedY, angle, trackPos, the previous steer and the preview's curvature flipped."""
    beams = [10.0 + 5.0 * i for i in range(19)]
    sectors = [200.0] * 36
    sectors[3], sectors[20] = 40.0, 12.0  # a car behind on the left, one ahead to the right
    state = raw(track=beams, speedY=[-20.0], angle=[0.3], trackPos=[0.4], wheelSpinVel=[40.0, 45.0, 50.0, 55.0],
                opponents=sectors)  # fmt: skip
    reflected = raw(track=beams[::-1], speedY=[20.0], angle=[-0.3], trackPos=[-0.4],
                    wheelSpinVel=[45.0, 40.0, 55.0, 50.0], opponents=sectors[::-1])  # fmt: skip
    closing, preview = torch.linspace(-0.5, 0.5, 36), torch.tensor([0.2, -0.5, 1.0])
    layout = ObservationLayout(2, preview=(25, 50, 100), opponent_motion=True)

    def observation(scr, steer, closing, preview):
        return torch.cat([observation_vector(scr, torch.tensor([steer]), 3608.45, stage=2), closing, preview])

    original = observation(state, 0.3, closing, preview)
    torch.testing.assert_close(mirror_observation(original, layout), observation(reflected, -0.3, closing.flip(0), -preview))
    torch.testing.assert_close(mirror_observation(mirror_observation(original, layout), layout), original)
    stage1 = ObservationLayout(1, lap_clock=False)
    batch = torch.stack([observation_vector(s, torch.tensor([0.3]), 3608.45, lap_clock=False) for s in (state, reflected)])
    mirrored = mirror_observation(batch, stage1)  # batched: each row its reflection (both steered 0.3 before)
    torch.testing.assert_close(mirrored[:, :31], batch.flip(0)[:, :31])
    assert mirrored.shape == (2, 32) and mirrored[0, 31] == -batch[0, 31]
    torch.testing.assert_close(mirror_action(torch.tensor([[0.4, -0.7]])), torch.tensor([[-0.4, -0.7]]))
    labelled = TensorDict(observation=original.unsqueeze(0).repeat(3, 1), action=torch.tensor([[0.4, -0.7]] * 3),
                          expert_pass=torch.tensor([1, 0, -1]), batch_size=[3])  # fmt: skip
    flipped = mirror_labels(labelled, layout)  # a pass on the left is one on the right in the mirror
    assert flipped["expert_pass"].tolist() == [-1, 0, 1] and flipped["action"][0].tolist() == pytest.approx([-0.4, -0.7])
    with pytest.raises(ValueError, match="an observation of 32 values is not one of the layout"):
        mirror_observation(batch, layout)
