"""The transform stack between a policy and ``TorcsEnv``, built from one configuration.

    env = TransformedEnv(TorcsEnv(port=3001), build_transforms(TransformsConfig()))

(:func:`racer.task.make_env` builds the env under it, a preview's track model included.)

Order: the optional HoldCommand (a command held for several ticks: a policy trained with ``env.action_repeat``
evaluated tick by tick), the optional StartNoise (on the command), DrivingAids (action -> command,
applied on the way in), the optional ConstantSpeed (seed 003's steering task: a
1-dim action, the pedals hold a speed), then on the way
out ObservationVector, the optional OpponentMotion (stage 2: the opponent
sectors' closing speeds), the optional TrackPreview (the track model's curvature
ahead), the optional CommandTransform (the high-level command), the optional camera image (ToTensorImage, the optional
ImagePool and CatFrames on the camera's frame), PrevSteerNoise (training mode only), optional VecNorm on the
observation, optional reward scaling and clipping, and EpisodeStats (with the
race's totals under stage 2). Every
path that drives the car (collection, training, evaluation, scoring) builds
its stack here from the same :class:`AidsConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from torchrl.envs.transforms import CatFrames, Compose, RewardClipping, RewardScaling, ToTensorImage, VecNormV2

from racer.keys import CAMERA, IMAGE, RGB

from racer.transforms.aids import AidsConfig, DrivingAids
from racer.transforms.command import CommandTransform, check_command_set, check_segment
from racer.transforms.episode_stats import EpisodeStats
from racer.transforms.hold_command import HoldCommand, check_hold
from racer.transforms.image_pool import ImagePool, check_factor, pooled_shape
from racer.transforms.observation import OBSERVATION, ObservationLayout, ObservationVector
from racer.transforms.opponent_motion import OpponentMotion
from racer.transforms.preview import TrackPreview
from racer.transforms.steer_noise import PrevSteerNoise
from racer.transforms.steer_task import ConstantSpeed, StartNoise


@dataclass
class TransformsConfig:
    """Settings of the stack; Hydra's ``transforms`` group maps onto it.

    Attributes:
        aids: the driving aids (one object for every path; a race of policies trained through different aids
            holds a tuple, one per car: :class:`racer.transforms.DrivingAids`).
        stage: observation stage, 1 (32 values) or 2 (68).
        lap_clock: Table 1's indices 29 and 30 (distFromStart / length, curLapTime / 120); False writes 0
            there (a student of several tracks then reads the track from its sensors, not its place on the lap).
        opponent_encoding: how stage 2 carries the opponent sectors, ``"linear"`` (Table 1: d / 200) or
            ``"log"`` (1 - ln(1 + d) / ln(201): :func:`racer.transforms.observation.encode_opponents`).
        opponent_motion: stage 2 only; append each opponent sector's closing speed (36 values,
            :class:`racer.transforms.opponent_motion.OpponentMotion`) after Table 1's 68.
        preview: m ahead of the car at which :class:`racer.transforms.preview.TrackPreview` appends the track
            model's curvature to the observation, one value each; empty (the default): Table 1's values alone.
        steer_noise: sigma of the previous-steer noise in training mode; 0 disables.
        vecnorm: normalise the observation with running statistics (TorchRL VecNormV2).
        vecnorm_decay: the running statistics' decay.
        reward_scale: multiply rewards by this (1 = off).
        reward_clip: clip rewards to [-reward_clip, reward_clip] after scaling (None = off).
        constant_speed: km/h; set, the policy's action is the steer alone and
            :class:`racer.transforms.steer_task.ConstantSpeed` holds this speed (seed 003's task); None: the
            policy's action is (steer, accel-brake).
        start_noise: sigma of N(0, sigma) on the command's steer over each episode's first
            ``start_noise_ticks`` ticks (:class:`racer.transforms.steer_task.StartNoise`); 0 disables.
        start_noise_ticks: steps the start noise lasts (ticks, 50 a second; ``env.action_repeat`` ticks each
            with a repeat).
        commands: append the high-level command of seeds 001/002's conditional imitation to the observation
            (:class:`racer.transforms.command.CommandTransform`: ``command_set``'s commands by segments of the
            lap), and write it as ``"high_level_command"``.
        command_set: ``"road"`` (follow_line, keep_left, keep_right) or ``"traffic"`` (pass_left, pass_right,
            hold): :data:`racer.transforms.command.COMMAND_SETS`.
        command_segment: (low, high) m each command lasts, drawn uniformly.
        command_settle: m at the start of each command's segment left out of its score.
        image: write the camera's frame (``env.camera``) as the policy's ``"image"``: float32 ``(3, H, W)`` in
            [0, 1] (TorchRL's ToTensorImage), the policy's input in place of ``"observation"``'s vector.
        image_frames: stack this many last frames in ``"image"`` (TorchRL's CatFrames: ``3 x image_frames``
            channels, the oldest first); 1: the frame alone.
        image_pool: average each ``image_pool x image_pool`` block of the frame
            (:class:`racer.transforms.image_pool.ImagePool`: a frame rendered that many times larger than
            ``"image"``, supersampled); 1: the frame as rendered.
        hold_ticks: send each command the stack makes at an episode's tick 0, K, 2K, ... for K ticks
            (:class:`racer.transforms.hold_command.HoldCommand`): the evaluation, tick by tick, of a policy trained
            with ``env.action_repeat=K``; 1: every tick's own command.
    """

    aids: AidsConfig | tuple[AidsConfig, ...] = field(default_factory=AidsConfig)
    stage: int = 1
    lap_clock: bool = True
    opponent_encoding: str = "linear"
    opponent_motion: bool = False
    preview: list[float] = field(default_factory=list)
    steer_noise: float = 0.15
    vecnorm: bool = False
    vecnorm_decay: float = 0.9999
    reward_scale: float = 1.0
    reward_clip: float | None = None
    constant_speed: float | None = None
    start_noise: float = 0.0
    start_noise_ticks: int = 150
    commands: bool = False
    command_set: str = "road"
    command_segment: list[float] = field(default_factory=lambda: [200.0, 500.0])
    command_settle: float = 100.0
    image: bool = False
    image_frames: int = 1
    image_pool: int = 1
    hold_ticks: int = 1

    def __post_init__(self) -> None:
        if self.image_frames < 1:
            raise ValueError(f"transforms.image_frames={self.image_frames}: give the frames to stack, >= 1")
        self.image_pool = check_factor(self.image_pool)
        self.hold_ticks = check_hold(self.hold_ticks)
        if self.reward_clip is not None and self.reward_clip <= 0:
            raise ValueError(f"reward_clip={self.reward_clip}: give a positive bound or None to switch clipping off")
        if self.reward_scale <= 0:
            raise ValueError(f"reward_scale={self.reward_scale} must be positive")
        self.preview = list(self.observation.preview)  # checked, as floats
        self.command_segment = list(check_segment(self.command_segment))
        check_command_set(self.command_set)
        if self.command_settle < 0:
            raise ValueError(f"transforms.command_settle={self.command_settle}: give the metres of each command's "
                             "segment left unscored, >= 0")  # fmt: skip

    @property
    def observation(self) -> ObservationLayout:
        """The layout of ``"observation"`` under these settings (stage, preview, lap clock, opponents' encoding and
        motion); ValueError naming a bad one."""
        return ObservationLayout(self.stage, tuple(self.preview), self.lap_clock, self.opponent_encoding,
                                 self.opponent_motion, self.command_set if self.commands else "")  # fmt: skip

    def with_observation(self, layout: ObservationLayout) -> TransformsConfig:
        """These settings with ``layout``'s observation (the one a student or a run's policy learnt from)."""
        return replace(self, stage=layout.stage, preview=list(layout.preview), lap_clock=layout.lap_clock,
                       opponent_encoding=layout.opponent_encoding, opponent_motion=layout.opponent_motion,
                       commands=bool(layout.commands), command_set=layout.commands or self.command_set)  # fmt: skip

    def image_shape(self, camera) -> tuple[int, int, int] | None:
        """(channels, height, width) of ``"image"`` from the env's ``camera`` (a
        :class:`racer.envs.torcs.camera.CameraConfig`, pooled by ``image_pool``); None without ``image``.
        ValueError when ``image_pool`` does not divide the camera's sides."""
        if not self.image:
            return None
        return pooled_shape((3 * self.image_frames, camera.height, camera.width), self.image_pool)

    @property
    def action_size(self) -> int:
        """Values in the policy's ``"action"``: 1 (the steer) under ``constant_speed``, else 2."""
        return 1 if self.constant_speed is not None else 2


def build_transforms(cfg: TransformsConfig | None = None, track=None) -> Compose:
    """The Compose of the stack for ``cfg`` (defaults: seed 004's aids, stage 1, noise 0.15); ``track`` is the
    :class:`racer.track.TrackModel` a preview reads (needed when ``cfg.preview`` is set)."""
    cfg = cfg or TransformsConfig()
    parts = [HoldCommand(cfg.hold_ticks)] if cfg.hold_ticks > 1 else []
    if cfg.start_noise > 0:
        parts.append(StartNoise(cfg.start_noise, cfg.start_noise_ticks))
    parts.append(DrivingAids(cfg.aids))
    if cfg.constant_speed is not None:
        parts.append(ConstantSpeed(cfg.constant_speed))
    parts.append(ObservationVector(cfg.stage, cfg.lap_clock, cfg.opponent_encoding))
    if cfg.opponent_motion:
        parts.append(OpponentMotion())
    if cfg.preview:
        if track is None:
            raise ValueError(f"transforms.preview={cfg.preview} needs the track's model: build the env with make_env "
                             "(it loads or builds the model), or pass track=TrackModel")  # fmt: skip
        parts.append(TrackPreview(track, cfg.preview))
    if cfg.commands:
        parts.append(CommandTransform(cfg.command_segment, cfg.command_settle, cfg.command_set))
    if cfg.image:
        parts.append(ToTensorImage(in_keys=[(CAMERA, RGB)], out_keys=[IMAGE]))
        if cfg.image_pool > 1:
            parts.append(ImagePool(cfg.image_pool))
        if cfg.image_frames > 1:
            parts.append(CatFrames(cfg.image_frames, dim=-3, in_keys=[IMAGE]))
    parts.append(PrevSteerNoise(cfg.steer_noise))
    if cfg.vecnorm:
        parts.append(VecNormV2(in_keys=[OBSERVATION], decay=cfg.vecnorm_decay, reduce_batch_dims=True))
    if cfg.reward_scale != 1.0:
        parts.append(RewardScaling(loc=0.0, scale=cfg.reward_scale))
    if cfg.reward_clip is not None:
        parts.append(RewardClipping(-cfg.reward_clip, cfg.reward_clip))
    parts.append(EpisodeStats(race=cfg.stage == 2))
    return Compose(*parts)
