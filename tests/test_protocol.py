"""The SCR wire format, on byte strings (no TORCS)."""

import json
from pathlib import Path

import numpy as np
import pytest

from racer import protocol
from racer.protocol import Command, ProtocolError

GOLDEN = json.loads((Path(__file__).parent / "data" / "golden-openloop.json").read_text())
TICK1 = (
    "(angle 0.00731915)(curLapTime -0.982)(damage 0)(distFromStart 3598.45)(distRaced 0)(fuel 100)(gear 0)"
    "(lastLapTime 0)(opponents" + " 200" * 36 + ")(racePos 1)(rpm 5235.99)(speedX -0.00933577)"
    "(speedY 0.0041654)(speedZ 0.000716319)(track 3.99992 4.14916 4.63832 5.69846 8.10257 11.9511 16.3439 200 "
    "103.726 62.28 44.7425 34.3712 27.0413 21.9301 15.7222 11.2321 9.19919 8.26641 8.0004)(trackPos 0.333364)"
    "(wheelSpinVel 0 0 0 0)(z 0.293014)(focus -1 -1 -1 -1 -1)"
)


def test_parse_standard_message():
    flat = protocol.parse_sensors(TICK1.encode() + b"\0")
    f = protocol.sensors_as_dict(flat)
    assert flat.shape == (protocol.SENSOR_SIZE,) == (79,)
    assert f["curLapTime"][0] == pytest.approx(-0.982)
    assert f["track"][0] == pytest.approx(3.99992) and f["track"][18] == pytest.approx(8.0004)
    assert f["track"][7] == 200 and f["gear"][0] == 0 and f["racePos"][0] == 1
    assert np.all(f["opponents"] == 200) and np.all(f["focus"] == -1)


def test_unknown_fields_ignored_and_order_not_assumed():
    groups = TICK1[1:-1].split(")(")
    shuffled = "".join(f"({g})" for g in reversed(groups)) + "(x 1.5)(y 2)(yaw 0.1)(speedGlobalX 3)"
    a = protocol.parse_sensors(TICK1.encode())
    b = protocol.parse_sensors(shuffled.encode())
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    "broken, field",
    [
        (TICK1.replace("(trackPos 0.333364)", ""), "trackPos"),
        (TICK1.replace("(wheelSpinVel 0 0 0 0)", "(wheelSpinVel 0 0 0)"), "wheelSpinVel"),
        (TICK1.replace("(fuel 100)", "(fuel abc)"), "fuel"),
    ],
)
def test_malformed_message_names_the_field(broken, field):
    with pytest.raises(ProtocolError, match=field):
        protocol.parse_sensors(broken.encode())


def test_garbage_is_a_protocol_error():
    with pytest.raises(ProtocolError):
        protocol.parse_sensors(b"\xff\xfe garbage (((")


def test_format_command_and_identify():
    assert protocol.format_command(Command(accel=1, steer=-0.25, gear=2, focus=0, meta=1)) == (
        b"(accel 1)(brake 0)(gear 2)(steer -0.25)(clutch 0)(focus 0)(meta 1)"
    )
    assert protocol.format_identify() == b"SCR(init -90 -75 -60 -45 -30 -20 -15 -10 -5 0 5 10 15 20 30 45 60 75 90)"
    with pytest.raises(ValueError, match="exactly 19"):
        protocol.format_identify((0, 1))
    with pytest.raises(ProtocolError, match="steer"):
        protocol.format_command(Command(steer=float("nan")))


def test_every_golden_message_parses():
    for key, text in GOLDEN["messages"].items():
        if text.startswith("("):
            protocol.parse_sensors(text.encode())


def test_sensor_table_gives_the_layout():
    assert list(protocol.SENSORS) == list(protocol.SENSOR_FIELDS) == list(protocol.SENSOR_SLICES)
    offset = 0
    for name, f in protocol.SENSORS.items():
        assert protocol.SENSOR_FIELDS[name] == f.count
        assert protocol.SENSOR_SLICES[name] == slice(offset, offset + f.count)
        assert f.low <= f.high and f.unit is not None and f.doc
        offset += f.count
    assert offset == protocol.SENSOR_SIZE


def test_golden_messages_lie_within_the_table_bounds():
    for text in GOLDEN["messages"].values():
        if text.startswith("("):
            for name, values in protocol.sensors_as_dict(protocol.parse_sensors(text.encode())).items():
                f = protocol.SENSORS[name]
                assert np.all((values >= f.low) & (values <= f.high)), (name, values)


def test_scr_rpm_unit():
    assert 5000 * protocol.SCR_RPM_PER_RPM == pytest.approx(5235.99, abs=0.01)  # car1-ow1's idle in the golden run


def test_env_and_gym_observation_bounds_come_from_the_table():
    from torchrl.data import Unbounded

    from racer.envs import TorcsEnv, TorcsGymEnv

    env = TorcsEnv()  # construction does not start TORCS
    gym_env = TorcsGymEnv()
    try:
        for name, f in protocol.SENSORS.items():
            spec = env.observation_spec["scr", name]
            assert spec.shape == (f.count,)
            if f.bounded:
                np.testing.assert_array_equal(spec.space.low.numpy(), np.full(f.count, f.low, np.float32))
                np.testing.assert_array_equal(spec.space.high.numpy(), np.full(f.count, f.high, np.float32))
            else:
                assert isinstance(spec, Unbounded), (name, spec)
            box = gym_env.observation_space[name]
            assert box.shape == (f.count,)
            np.testing.assert_array_equal(box.low, np.full(f.count, f.low, np.float32))
            np.testing.assert_array_equal(box.high, np.full(f.count, f.high, np.float32))
        assert env.observation_spec["scr", "track"].space.high.max() == 200
    finally:
        gym_env.close()
        env.close()
