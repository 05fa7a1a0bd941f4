"""Distilling an expert into the student: BC, DAgger and DA-RB on real TORCS, on one track or several.

The expert is the analytic teacher (``expert=teacher``) or the planning
teacher on each track's model after its ``practice`` laps (``expert=planner``); with ``tracks=[...]``
every stage drives its steps split evenly over the tracks (one TORCS each, on
consecutive ports from ``env.port``) and laps each of them.

bc      record ``demo_steps`` teacher transitions through the same aids, train the
        student with Eq. 7 (corner weighting, previous-steer noise) on an 80/20
        split with early stopping, then drive one closed-loop lap.
dagger  bc first (the aggregate is seeded with teacher demonstrations over the
        full lap), then ``iterations`` of: the learner drives ``steps_per_iter``
        steps (the teacher's action is executed instead with probability
        ``mix ** iteration``), the teacher relabels every visited state, the
        data joins the aggregate, the student retrains; a lap after each.
da_rb   as dagger, but only DA-RB's critical states of each iteration
        (criterion above ``alpha`` times its maximum) join, and they stay in a
        replay buffer across iterations.
dart    bc first, then ``iterations`` of: the expert drives ``steps_per_iter``
        steps with N(0, Sigma) added to its actions (each draw held
        ``loss.expert_noise_ticks`` ticks), its clean actions the labels; the
        data joins the aggregate, the student retrains, and Sigma becomes the
        covariance of the retrained student's errors on those states (DART,
        :mod:`racer.training.perturb`; the first from the demonstrations).
smile   SMILe (seed 000, Ross and Bagnell's Algorithm 4.1): bc's student is
        the first; then ``iterations`` of: the mixture of Eq. 4
        (:func:`racer.models.smile_weights`, ``loss.smile_alpha``) drives
        ``steps_per_iter`` steps, the expert or one of the students chosen
        afresh each tick, the expert labels the states, and a new student
        (freshly initialised) is trained on those states alone and joins the
        mixture. A stage's policy is the mixture of its students without the
        expert (:class:`racer.models.Mixture`), which laps, races and is saved.
Wherever the expert's action is executed, ``loss.expert_noise`` and
``loss.triangular`` perturb it (:meth:`ImitationTrainer.perturbations`).
Every stage trains with :class:`racer.losses.DAggerLoss` (one per track, each
with its expert, all on the one student): ``drive`` labels each visited state through its ``relabel`` and
``fit`` minimises its Eq. 7 on the aggregate, which on labelled data is
BCLoss's value. DA-RB's selection stays here (which states join the
aggregate), so the loss itself weighs every aggregated state.
A camera student (``model=camera``, :class:`racer.models.CameraStudent`) learns the same way from the frames
each course renders (``env.camera``): ``drive`` stores them beside the observations (uint8, as the env gives
them) and the loss feeds them to the student.
Each stage's student is the best validation loss of its fit; the run keeps the
stage whose closed-loop laps were fastest (summed over the tracks; without a
lap on each, the one that drove furthest; with opponents, the least damaged of
those that lapped every track, then the fastest). With opponents and
``select_races=N``, each stage also races N races of each course's race from
the last grid slot (:func:`racer.evaluation.races.selection_races`), and the
stages are kept by those races instead: most finished, then least mean damage,
then the best mean position (:func:`_better`). ``loss.keep=last`` keeps the
final stage instead.

Writes ``student.pt`` (the kept stage's student, for smile its mixture; a student is the base for
residual_sac),
``stages/STAGE.pt`` (every stage's student, e.g. ``stages/dagger_3.pt``),
``distill.csv`` (one row per stage, ``kept`` = 1 on the kept one; for dart the standard deviations of the
noise its states were driven with, ``noise_steer`` and ``noise_accel_brake``),
``selection/STAGE/`` (the selection races' files, with ``select_races``),
``dataset/`` (the aggregate, memmap) and, after every stage, ``stage/`` (the
student, the best so far, the aggregate, the rows and the random states,
atomic): ``resume=RUN`` goes on after the last finished stage.
"""

from __future__ import annotations

import copy
import random
from dataclasses import dataclass, replace
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from tqdm import tqdm

from racer.atomic import atomic_dir, verify_dir, write_csv
from racer.envs import RaceConfig
from racer.envs.step import advance
from racer.laps import LapResult, drive, env_steps
from racer.evaluation.races import race_seed, selection_key, selection_races
from racer.training.lead_in import LeadIn
from racer.training.perturb import FittedNoise, SteerNoise, TriangularSteer, fit_covariance
from racer.keys import ACTION, DONE, EXPERT_PASS, LEARNER_ACTION, NEXT, OBSERVATION
from racer.losses import DAggerLoss, critical_states
from racer.models import CameraStudent, Mixture, MixturePolicy, Student, StudentPolicy, smile_weights
from racer.models.student import frame_keys, student_inputs
from racer.teacher import Teacher
from racer.teacher.planner import Planner
from racer.teacher.practice import practise, practise_commands
from racer.teacher.traffic import pass_side
from racer.track import TrackModel
from racer.warmup import track_and_car, track_model
from racer.training.checkpoint import load_file, rng_state, set_rng_state
from racer.training.resolve import expert_params
from racer.task import make_env
from racer.transforms.mirror import mirror_labels

MODES = ("bc", "dagger", "da_rb", "dart", "smile")
STAGE = "stage"  # the last finished stage of a run: what resume= goes on from


class ImitationTrainer:
    """Runs one of :data:`MODES` from :class:`racer.training.config.RunSettings`."""

    def __init__(self, settings, run_dir: Path) -> None:
        s = self.s = settings
        if s.loss.name not in MODES:
            raise ValueError(f"loss={s.loss.name!r}: the imitation trainer runs {MODES}")
        self.run_dir = Path(run_dir)
        t = s.transforms
        if s.model.camera_vector is not None:  # a student of the frames every course renders (env.camera)
            self.student = CameraStudent(s.env.camera, s.model.camera_vector, t.observation, t.aids.to_dict(),
                                         s.model.cnn_norm)  # fmt: skip
        else:
            self.student = Student(t.observation, aids=t.aids.to_dict(), branched=s.loss.pass_weight > 0,
                                   conditional=s.model.conditional)  # fmt: skip
        races = s.races or (s.env.race,)
        self.traffic = any(race.opponents for race in races)  # stages are then kept by damage first (_better)
        self.courses = [self._course(race, s.env.port + i) for i, race in enumerate(races)]
        for i, course in enumerate(self.courses):
            course.env.set_seed(s.seed + i)  # random_grid's draws (course i: seed + i)
        self.rows: list[dict] = []  # one per stage, as in distill.csv
        self.best_row: int | None = None  # the stage whose student is kept
        self.best_state: dict | None = None
        self.covariance: torch.Tensor | None = None  # loss=dart: the noise of the next iteration (refit_noise)
        self.members: list[dict] = []  # loss=smile: every iteration's student (state dicts, oldest first)

    def _course(self, race, port: int) -> Course:
        """The env (its own TORCS on ``port``) and the expert's loss for one of the run's races."""
        s = self.s
        model = car = None
        if s.expert == "planner":
            model, car, _ = track_and_car(race, port, s.track_cache)
        elif s.transforms.preview:
            model, _ = track_model(race, port, s.track_cache)
        params = expert_params(s.expert, s.teacher_params)
        if s.expert == "planner":
            expert = Planner(model, car, params, s.traffic, s.transforms.command_set)
            done = practise(expert, race, port, s.practice, max_slide=s.practice_slide)
            laps = [r.first_lap for r in done.laps if r.first_lap]
            print(f"{race.track}: the planner practised {len(done.laps)} lap(s) in {done.wall_s:.1f} s"
                  + (f", fastest {min(laps):.3f} s" if laps else ", none complete"))  # fmt: skip
            if s.transforms.commands:  # and each commanded line, so it executes every command
                practise_commands(expert, race, port, s.practice, s.practice_slide)
        else:
            expert = Teacher(params)
        env = make_env(replace(s.env, race=race, port=port), s.transforms, track=model)
        env.transform.eval()  # stored observations carry no noise; the loss perturbs each batch
        loss = DAggerLoss(self.student, expert, corner_weight=s.loss.corner_weight, steer_noise=s.transforms.steer_noise,
                          traffic_weight=s.loss.traffic_weight, traffic_range=s.loss.traffic_range,
                          pass_weight=s.loss.pass_weight,
                          speed_weight=s.loss.speed_weight if s.model.conditional else 0.0)  # fmt: skip
        return Course(race, env, loss, model)

    @property
    def loss(self) -> DAggerLoss:
        """The first course's loss (every course's loss trains the one student the same way)."""
        return self.courses[0].loss

    # -- data ----------------------------------------------------------------

    def perturbations(self, iteration: int) -> list:
        """The perturbations of the expert's executed actions that the config asks for
        (:mod:`racer.training.perturb`): ``loss.expert_noise`` and ``loss.triangular``, the latter's draws seeded
        by the run's seed and ``iteration``."""
        s = self.s.loss
        out = []
        if s.expert_noise:
            out.append(SteerNoise(s.expert_noise, s.expert_noise_ticks))
        if s.triangular:
            out.append(TriangularSteer(s.triangular, s.triangular_ticks, s.triangular_every,
                                       seed=f"{self.s.seed}/{iteration}"))  # fmt: skip
        return out

    def drive(self, steps: int, learner: bool, teacher_prob: float, desc: str, iteration: int = 0,
              extra: tuple = (), policy=None) -> TensorDict:  # fmt: skip
        """Drive ``steps`` steps, split evenly over the courses (each restarting after its episodes); label
        every state with the course's expert's action (its loss's ``relabel`` on the step's td, once: the
        label is also what the expert would execute).

        The executed action is the expert's (``learner=False``, during an episode's lead-in of up to
        ``loss.lead_in`` m, its distances drawn by a generator seeded by the run's seed and ``iteration``, or
        with probability ``teacher_prob``; perturbed by :meth:`perturbations` and then by ``extra``, e.g. DART's
        :class:`racer.training.perturb.FittedNoise`) or the learner's (``policy``; None: the student). Returns
        ``observation`` (``(steps, obs)``), ``action`` (expert labels), ``learner_action`` and ``expert_pass``
        (``(steps,)``: the side of the pass the expert had under way as it labelled the state,
        :func:`racer.teacher.traffic.pass_side`), and for a camera student the frames it reads (``("camera",
        "rgb")`` uint8 ``(steps, H, W, 3)``, with depth ``("camera", "depth")``).
        """
        policy = policy or StudentPolicy(self.student)
        perturb = self.perturbations(iteration) + list(extra)
        obs, labels, mine, sides = [], [], [], []
        frames = {key: [] for key in frame_keys(self.student)}
        shares = [steps // len(self.courses) + (i < steps % len(self.courses)) for i in range(len(self.courses))]
        bar = tqdm(total=steps, desc=desc, unit="step", leave=False)
        lead = LeadIn(0.0, self.s.loss.lead_in if learner else 0.0, seed=f"{self.s.seed}/{iteration}")
        tick = 0
        for course, share in zip(self.courses, shares):
            env = course.env
            td = env.reset()
            lead.start()
            for _ in range(share):
                label = course.loss.relabel(td).get(ACTION)
                sides.append(pass_side(course.loss.expert))
                own = policy(td.clone())[ACTION] if learner else label
                executed = label if (not learner or lead.leading(td) or random.random() < teacher_prob) else own
                if executed is label:
                    for p in perturb:
                        executed = p(executed, tick)
                tick += 1
                obs.append(td[OBSERVATION])
                for key, seen in frames.items():
                    seen.append(td[key])
                labels.append(label)
                mine.append(own)
                td = env.step(td.set(ACTION, executed))
                if td[NEXT, DONE].item():
                    td = env.reset()
                    lead.start()
                else:
                    td = advance(td)
                bar.update()
        bar.close()
        data = TensorDict(
            observation=torch.stack(obs), action=torch.stack(labels), learner_action=torch.stack(mine),
            expert_pass=torch.tensor(sides, dtype=torch.int64), batch_size=[steps],
        )  # fmt: skip
        for key, seen in frames.items():
            data.set(key, torch.stack(seen))
        return data

    # -- training --------------------------------------------------------------

    def fit(self, data: TensorDict) -> float:
        """Train the student on ``data`` (80/20 split, early stopping); returns the best validation loss."""
        s = self.s
        n = len(data)
        order = torch.randperm(n)
        n_val = max(1, int(n * s.loss.val_fraction))
        val, train = data[order[:n_val]], data[order[n_val:]]
        if s.loss.mirror:  # each state's mirror image on the same side of the split
            layout = s.transforms.observation
            val, train = (torch.cat([part, mirror_labels(part, layout)]) for part in (val, train))
        loss = self.loss  # every state of data carries its label: the expert is not called again
        opt = torch.optim.Adam(self.student.parameters(), lr=s.loss.lr)
        best, best_state, bad = float("inf"), None, 0
        bar = tqdm(range(s.loss.epochs), desc=f"fitting on {n} states", unit="epoch", leave=False)
        for _ in bar:
            loss.train()
            for idx in torch.randperm(len(train)).split(s.loss.batch_size):
                opt.zero_grad()
                loss(train[idx])["loss_dagger"].backward()
                opt.step()
            loss.eval()
            v = self.validation_loss(val)
            bar.set_postfix(validation=f"{v:.5f}")
            if v < best - 1e-6:
                best, best_state, bad = v, self.snapshot_student(), 0
            else:
                bad += 1
                if bad >= s.loss.patience:
                    break
        bar.close()
        self.student.load_state_dict(best_state)
        return best

    def validation_loss(self, val: TensorDict) -> float:
        """The loss (eval mode, no gradients) on ``val``: at once for a student of the vector, for a camera
        student as the mean over chunks of ``loss.batch_size`` states (the CNN's activations of a whole
        validation set would not fit in memory), weighted by their sizes."""
        with torch.no_grad():
            total = sum(self.loss(part)["loss_dagger"].item() * len(part) for part in val.split(self.chunk(len(val))))
        return total / len(val)

    def chunk(self, n: int) -> int:
        """States per forward pass without gradients over ``n`` states: all ``n`` for a student of the vector,
        ``loss.batch_size`` for a camera student."""
        return self.s.loss.batch_size if frame_keys(self.student) else n

    # -- the stage's policy ----------------------------------------------------------

    def snapshot_student(self) -> dict:
        """A copy of the student's state dict."""
        return {k: t.clone() for k, t in self.student.state_dict().items()}

    def snapshot(self) -> dict:
        """The stage's network(s) as tensors (what ``best_state`` keeps): the student's state dict, or for smile
        ``{"members": [state dict, ...]}``."""
        if self.s.loss.name == "smile":
            return {"members": [dict(m) for m in self.members]}
        return self.snapshot_student()

    def model(self, snapshot: dict | None = None) -> Student | Mixture:
        """The network of ``snapshot`` (None: the stage's now): the student, or for smile the mixture of every
        iteration's student without the expert (:func:`racer.models.smile_weights`, renormalised)."""
        if self.s.loss.name != "smile":
            if snapshot is not None:
                self.student.load_state_dict(snapshot)
            return self.student
        states = self.members if snapshot is None else snapshot["members"]
        members = []
        for state in states:
            member = copy.deepcopy(self.student)
            member.load_state_dict(state)
            members.append(member.eval())
        return Mixture(members, smile_weights(len(members), self.s.loss.smile_alpha, expert=False))

    def stage_policy(self) -> StudentPolicy | MixturePolicy:
        """:meth:`model` as the policy that laps and races the stage."""
        model = self.model()
        return MixturePolicy(model) if isinstance(model, Mixture) else StudentPolicy(model)

    def closed_loop_laps(self) -> list[LapResult]:
        """One standing-start attempt at a lap of :meth:`stage_policy` on each course (at most ``eval_max_ticks``
        ticks each); deterministic but for smile's mixture, which draws a member each tick."""
        policy = self.stage_policy()
        return [drive(env_steps(c.env, policy), laps=1, max_ticks=self.s.eval_max_ticks) for c in self.courses]

    def selection_races(self, stage: str) -> dict:
        """``select_races`` races of each course's race from its last grid slot (:func:`selection_races`, each
        lap within ``eval_max_ticks``); returns the row's ``races_finished`` (of all courses' races),
        ``race_damage``, ``race_position`` and ``race_time`` (means over them; no time unless every course
        finished a race). They run on their own TORCS, on the port after
        the courses' (``env.port + len(courses)``), and write ``selection/STAGE/`` (``selection/STAGE/TRACK/``
        with several courses)."""
        s = self.s
        results = []
        for c in self.courses:
            out = self.run_dir / "selection" / _file_name(stage) / (c.race.track if len(self.courses) > 1 else "")
            config = replace(s.env, race=c.race, port=s.env.port + len(self.courses))
            results.append(selection_races(self.stage_policy(), config, s.transforms, out, s.select_races,
                                           s.select_noise, s.eval_max_ticks, track=c.model))  # fmt: skip
        n = len(results)
        times = [r["race_time"] for r in results]
        return {"races_finished": sum(r["races_finished"] for r in results),
                "race_damage": round(sum(r["race_damage"] for r in results) / n, 1),
                "race_position": round(sum(r["race_position"] for r in results) / n, 2),
                "race_time": round(sum(times) / n, 3) if None not in times else None}  # fmt: skip

    def record(self, stage: str, data_size: int, val_loss: float) -> None:
        """Drive the stage's closed-loop laps (and its selection races), keep the student if it is the best stage
        so far (:func:`_better`), save it as ``stages/STAGE.pt`` and write ``distill.csv``: ``lap_time`` (s, the
        sum of the courses' laps when every course lapped, else empty), ``distance`` (m, summed) and ``damage``
        (points, summed), with several courses ``lap_time/TRACK`` and ``distance/TRACK`` for each, and with
        ``select_races`` the columns of :meth:`selection_races`."""
        attempts = self.closed_loop_laps()
        laps = [a.first_lap for a in attempts]
        row = {"stage": stage, "transitions": data_size, "val_loss": val_loss,
               "lap_time": round(sum(laps), 3) if all(laps) else "",
               "distance": round(sum(a.distance for a in attempts), 1),
               "damage": round(sum(a.damage for a in attempts))}  # fmt: skip
        if len(self.courses) > 1:
            for course, lap, attempt in zip(self.courses, laps, attempts):
                row[f"lap_time/{course.race.track}"] = lap if lap else ""
                row[f"distance/{course.race.track}"] = round(attempt.distance, 1)
        if self.s.loss.name == "dart":  # the noise this stage's new states were driven with (none for bc)
            sd = self.covariance.diagonal().sqrt().tolist() if self.covariance is not None else [0.0, 0.0]
            row["noise_steer"], row["noise_accel_brake"] = round(sd[0], 4), round(sd[1], 4)
        if self.s.select_races:
            row.update(self.selection_races(stage))
        self.model().save(self.run_dir / "stages" / f"{_file_name(stage)}.pt")
        row["kept"] = 0
        if self.best_row is None or self.s.loss.keep == "last" or _better(row, self.rows[self.best_row], self.traffic):
            self.best_row = len(self.rows)
            self.best_state = self.snapshot()
        self.rows.append(row)
        for i, r in enumerate(self.rows):
            r["kept"] = int(i == self.best_row)
        shown = ", ".join(
            (f"{c.race.track} " if len(self.courses) > 1 else "")
            + (f"lap {lap:.3f} s" if lap else f"no lap (drove {a.distance:.0f} m)")
            for c, lap, a in zip(self.courses, laps, attempts)
        )  # fmt: skip
        if "races_finished" in row:
            shown += (f"; selection races: {row['races_finished']} finished, mean damage {row['race_damage']}, "
                      f"mean position {row['race_position']}")  # fmt: skip
        print(f"{stage}: {data_size} transitions, validation loss {val_loss:.5f}, {shown}")
        columns = [k for k in dict.fromkeys(k for r in self.rows for k in r) if k != "kept"] + ["kept"]
        # every row's columns (a resumed run may add some); rewritten whole (and atomically) each stage
        write_csv(self.run_dir / "distill.csv", self.rows, columns)

    def refit_noise(self, data: TensorDict) -> None:
        """``loss=dart``: the next iteration's noise covariance, :func:`racer.training.perturb.fit_covariance` of
        the retrained student's actions against the labels on ``data`` (the states the expert just drove);
        printed as the two actions' standard deviations. Other modes: nothing."""
        if self.s.loss.name != "dart":
            return
        student = self.student.eval()
        with torch.no_grad():
            actions = torch.cat([student(*student_inputs(student, part)) for part in data.split(self.chunk(len(data)))])
        self.covariance = fit_covariance(actions, data[ACTION])
        sd = self.covariance.diagonal().sqrt().tolist()
        print(f"DART noise for the next iteration: sd {sd[0]:.4f} steer, {sd[1]:.4f} accel-brake")

    # -- stages ------------------------------------------------------------------

    def save_stage(self, iteration: int, aggregate: TensorDict) -> None:
        """``stage/`` (atomic): everything a resumed run needs to go on after ``iteration`` (0 = the BC stage)."""
        with atomic_dir(self.run_dir / STAGE) as tmp:
            torch.save(
                {"iteration": iteration, "student": self.student.state_dict(), "best_state": self.best_state,
                 "best_row": self.best_row, "rows": self.rows, "rng": rng_state(), "covariance": self.covariance,
                 "members": self.members,
                 "grids": [c.env.base_env.grid_rng_state() for c in self.courses]},
                tmp / "state.pt",
            )  # fmt: skip
            aggregate.memmap(tmp / "aggregate")  # a copy: the aggregate stays in memory

    def load_stage(self) -> tuple[int, TensorDict]:
        """Restore the last finished stage; returns (its iteration, the aggregate so far)."""
        folder = self.run_dir / STAGE
        if not (folder / "state.pt").is_file():
            raise FileNotFoundError(f"resume={self.run_dir}: no finished stage to go on from ({folder} is missing)")
        verify_dir(folder)  # its manifest: a damaged stage is refused, naming the file
        state = load_file(folder / "state.pt", "start the run anew (without resume=)")
        self.student.load_state_dict(state["student"])
        self.best_state, self.best_row, self.rows = state["best_state"], state["best_row"], state["rows"]
        self.covariance = state.get("covariance")  # (stages of older runs have neither: not DART, not SMILe)
        self.members = state.get("members", [])
        set_rng_state(state["rng"])
        for course, grid in zip(self.courses, state.get("grids", [])):  # (stages of older runs have none)
            course.env.base_env.set_grid_rng_state(grid)
        aggregate = TensorDict.load_memmap(folder / "aggregate").clone()
        if self.s.loss.pass_weight > 0 and EXPERT_PASS not in aggregate.keys():
            raise ValueError(f"resume={self.run_dir}: its aggregate has no expert pass decisions (a run of an "
                             "earlier racer); resume it with loss.pass_weight=0 or start anew")  # fmt: skip
        print(f"resumed {self.run_dir} after stage {self.rows[-1]['stage']!r}")
        return state["iteration"], aggregate

    def run(self, resume: bool = False) -> dict:
        """All stages (after the last finished one when ``resume``); writes ``student.pt`` (the kept
        stage's student) and ``dataset/`` (the whole aggregate)."""
        s = self.s.loss
        try:
            if resume:
                done, aggregate = self.load_stage()
            else:
                aggregate = self.drive(s.demo_steps, learner=False, teacher_prob=1.0, desc="teacher demonstrations")
                loss = self.fit(aggregate)
                if s.name == "smile":
                    self.members = [self.snapshot_student()]
                self.record("bc", len(aggregate), loss)
                self.refit_noise(aggregate)
                self.save_stage(0, aggregate)
                done = 0
            for it in range(done + 1, s.iterations + 1 if s.name != "bc" else 1):
                if s.name == "dart":  # the expert drives, with noise fitted to the learner's errors so far
                    noise = FittedNoise(self.covariance, s.expert_noise_ticks, seed=race_seed(self.s.seed, it))
                    visited = self.drive(s.steps_per_iter, learner=False, teacher_prob=1.0, desc=f"iteration {it}",
                                         iteration=it, extra=(noise,))  # fmt: skip
                elif s.name == "smile":  # the mixture of Eq. 4 drives: the expert or one of the students, each tick
                    expert_share = smile_weights(len(self.members), s.smile_alpha)[0]
                    visited = self.drive(s.steps_per_iter, learner=True, teacher_prob=expert_share,
                                         desc=f"iteration {it}", iteration=it, policy=self.stage_policy())  # fmt: skip
                else:
                    visited = self.drive(s.steps_per_iter, learner=True, teacher_prob=s.mix**it, desc=f"iteration {it}",
                                         iteration=it)  # fmt: skip
                if s.name == "da_rb":
                    keep = critical_states(visited[LEARNER_ACTION], visited[ACTION], s.alpha, s.criterion)
                    visited = visited[keep]
                if EXPERT_PASS not in aggregate.keys():  # a resumed aggregate of an earlier racer
                    visited = visited.exclude(EXPERT_PASS)
                aggregate = torch.cat([aggregate, visited]) if len(visited) else aggregate
                if s.name == "smile":  # a new student, trained on the states its predecessors visited alone
                    for layer in self.student.modules():
                        if hasattr(layer, "reset_parameters"):
                            layer.reset_parameters()
                    loss = self.fit(visited)
                    self.members.append(self.snapshot_student())
                else:
                    loss = self.fit(aggregate)
                self.record(f"{s.name} {it}", len(aggregate), loss)
                self.refit_noise(visited)
                self.save_stage(it, aggregate)
            self.model(self.best_state).save(self.run_dir / "student.pt")
            with atomic_dir(self.run_dir / "dataset") as tmp:
                aggregate.memmap_(tmp)
        finally:
            for course in self.courses:
                course.env.close()
        kept = self.rows[self.best_row]["stage"]
        return {"stages": len(self.rows), "kept": kept, "student": str(self.run_dir / "student.pt")}


@dataclass
class Course:
    """One track of a distillation: its race, its env (TorcsEnv under the run's stack), the loss of its
    expert and the track model (None when neither the planner nor a preview needs one)."""

    race: RaceConfig
    env: TransformedEnv
    loss: DAggerLoss
    model: TrackModel | None = None


def _file_name(stage: str) -> str:
    """A stage's name as a file name: ``dagger 3`` -> ``dagger_3``."""
    return stage.replace(" ", "_")


def _better(row: dict, best: dict, traffic: bool = False) -> bool:
    """With selection races in both rows, their order is :func:`selection_key`'s (finished races, then positions
    gained against damage, then race time). Otherwise a faster lap (summed over the courses) wins; laps on every course beat a missing
    one; without, the longer drive wins. In ``traffic`` (opponents on a course) less damage wins among laps
    on every course, and a faster lap between equal damage."""
    if "races_finished" in row and "races_finished" in best:
        return selection_key(row) < selection_key(best)
    if row["lap_time"] != "" and best["lap_time"] != "":
        damage, best_damage = row.get("damage", 0), best.get("damage", 0)  # (rows of older runs have none)
        if traffic and damage != best_damage:
            return damage < best_damage
        return row["lap_time"] < best["lap_time"]
    if row["lap_time"] != "" or best["lap_time"] != "":
        return row["lap_time"] != ""
    return row["distance"] > best["distance"]
