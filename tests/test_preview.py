"""The track preview: the model's curvature ahead appended to the observation, its spec, config and checkpoints."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from racer.keys import OBSERVATION, SCR
from racer.models import Student, StudentPolicy
from racer.transforms.observation import ObservationLayout
from racer.track import TrackModel
from racer.transforms import TrackPreview, TransformsConfig, build_transforms
from racer.transforms.preview import PREVIEW_SCALE


def _model():
    n, step = 100, 2.0  # a 200 m loop whose curvature ramps up along the lap
    return TrackModel(name="road/test", length=n * step, step=step, curvature=np.linspace(0.0, 0.099, n), width=np.full(n, 12.0))


def test_preview_reads_the_curvature_ahead_wrapping_round_the_lap():
    model = _model()
    preview = TrackPreview(model, [10, 25])
    td = TensorDict({SCR: TensorDict(distFromStart=torch.tensor([[3.0], [180.0]]), batch_size=[2]),
                     OBSERVATION: torch.zeros(2, 32)}, batch_size=[2])  # fmt: skip
    out = preview._write(td)[OBSERVATION]
    assert out.shape == (2, 34) and out.dtype == torch.float32
    want = model.curvature_at(np.array([[13.0, 28.0], [190.0, 205.0]])) * PREVIEW_SCALE  # 205 m is 5 m into lap 2
    assert torch.allclose(out[:, 32:], torch.tensor(want, dtype=torch.float32), atol=1e-6)
    assert torch.equal(out[:, :32], torch.zeros(2, 32))


def test_preview_config_checks_and_sizes():
    assert TransformsConfig().observation.size == 32 and TransformsConfig(preview=[20, 50]).observation.size == 34
    assert TransformsConfig(stage=2, preview=[20]).observation.size == 69
    with pytest.raises(ValueError, match=r"transforms.preview has -5.0"):
        TransformsConfig(preview=[20, -5])
    with pytest.raises(ValueError, match="needs the track's model"):
        build_transforms(TransformsConfig(preview=[20]))
    names = [type(t).__name__ for t in build_transforms(TransformsConfig(preview=[20]), track=_model())]
    assert names.index("TrackPreview") == names.index("ObservationVector") + 1  # before noise and normalisation


def test_a_student_keeps_its_preview_in_its_checkpoint(tmp_path):
    Student(ObservationLayout(preview=(20.0, 50.0, 100.0))).save(tmp_path / "s.pt")
    loaded = Student.load(tmp_path / "s.pt")
    assert loaded.observation.preview == (20.0, 50.0, 100.0) and loaded.obs_dim == 35
    policy = StudentPolicy(loaded)
    assert policy.observation == ObservationLayout(stage=1, preview=(20.0, 50.0, 100.0))
    with pytest.raises(ValueError, match="35 inputs with a 0-value preview read no stage"):
        ObservationLayout.of_size(35)
