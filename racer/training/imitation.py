"""Distilling the analytic teacher into the student: BC, DAgger and DA-RB on real TORCS.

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
Every stage trains with one :class:`racer.losses.DAggerLoss` (the teacher as
expert): ``drive`` labels each visited state through its ``relabel`` and
``fit`` minimises its Eq. 7 on the aggregate, which on labelled data is
BCLoss's value. DA-RB's selection stays here (which states join the
aggregate), so the loss itself weighs every aggregated state.
Each stage's student is the best validation loss of its fit; the run keeps the
stage whose closed-loop lap was fastest (without any lap, the one that drove
furthest). Writes ``student.pt`` (the kept stage's student; the base for
residual_sac), ``distill.csv`` (one row per stage, ``kept`` = 1 on the kept
one), ``dataset/`` (the aggregate, memmap) and, after every stage, ``stage/``
(the student, the best so far, the aggregate, the rows and the random states,
atomic): ``resume=RUN`` goes on after the last finished stage.
"""

from __future__ import annotations

import csv
import io
import random
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from tqdm import tqdm

from racer.atomic import atomic_dir, verify_dir, write_text
from racer.envs import TorcsEnv
from racer.envs.step import advance
from racer.evaluation.laps import LapResult, drive, env_steps
from racer.keys import ACTION, DONE, LEARNER_ACTION, NEXT, OBSERVATION
from racer.losses import DAggerLoss, critical_states
from racer.models import Student, StudentPolicy
from racer.teacher import Teacher, TeacherParams
from racer.training.checkpoint import load_file, rng_state, set_rng_state
from racer.transforms import build_transforms
from racer.transforms.observation import SIZES

MODES = ("bc", "dagger", "da_rb")
STAGE = "stage"  # the last finished stage of a run: what resume= goes on from


class ImitationTrainer:
    """Runs one of :data:`MODES` from :class:`racer.training.settings.RunSettings`."""

    def __init__(self, settings, run_dir: Path) -> None:
        s = self.s = settings
        if s.loss.name not in MODES:
            raise ValueError(f"loss={s.loss.name!r}: the imitation trainer runs {MODES}")
        self.run_dir = Path(run_dir)
        params = TeacherParams.load(s.teacher_params) if s.teacher_params else TeacherParams()
        self.teacher = Teacher(params)
        self.env = TransformedEnv(TorcsEnv(s.env), build_transforms(s.transforms))
        self.env.transform.eval()  # stored observations carry no noise; the loss perturbs each batch
        self.student = Student(SIZES[s.transforms.stage], aids=s.transforms.aids.to_dict())
        self.loss = DAggerLoss(self.student, self.teacher, corner_weight=s.loss.corner_weight, steer_noise=s.transforms.steer_noise)
        self.rows: list[dict] = []  # one per stage, as in distill.csv
        self.best_row: int | None = None  # the stage whose student is kept
        self.best_state: dict | None = None

    # -- data ----------------------------------------------------------------

    def drive(self, steps: int, learner: bool, teacher_prob: float, desc: str) -> TensorDict:
        """Drive ``steps`` steps, restarting after each episode; label every state with the teacher's action
        (``self.loss.relabel`` on the step's td, once: the label is also what the teacher would execute).

        The executed action is the teacher's (``learner=False``, or with probability
        ``teacher_prob``) or the student's. Returns ``observation`` (``(steps, obs)``),
        ``action`` (teacher labels) and ``learner_action``.
        """
        policy = StudentPolicy(self.student)
        obs, labels, mine = [], [], []
        td = self.env.reset()
        for _ in tqdm(range(steps), desc=desc, unit="step", leave=False):
            label = self.loss.relabel(td).get(ACTION)
            own = policy(td.clone())[ACTION] if learner else label
            executed = label if (not learner or random.random() < teacher_prob) else own
            obs.append(td[OBSERVATION])
            labels.append(label)
            mine.append(own)
            td = self.env.step(td.set(ACTION, executed))
            td = self.env.reset() if td[NEXT, DONE].item() else advance(td)
        return TensorDict(
            observation=torch.stack(obs), action=torch.stack(labels), learner_action=torch.stack(mine),
            batch_size=[steps],
        )  # fmt: skip

    # -- training --------------------------------------------------------------

    def fit(self, data: TensorDict) -> float:
        """Train the student on ``data`` (80/20 split, early stopping); returns the best validation loss."""
        s = self.s
        n = len(data)
        order = torch.randperm(n)
        n_val = max(1, int(n * s.loss.val_fraction))
        val, train = data[order[:n_val]], data[order[n_val:]]
        loss = self.loss  # every state of data carries its label: the expert is not called again
        opt = torch.optim.Adam(self.student.parameters(), lr=s.loss.lr)
        best, best_state, bad = float("inf"), None, 0
        for _ in range(s.loss.epochs):
            loss.train()
            for idx in torch.randperm(len(train)).split(s.loss.batch_size):
                opt.zero_grad()
                loss(train[idx])["loss_dagger"].backward()
                opt.step()
            loss.eval()
            with torch.no_grad():
                v = loss(val)["loss_dagger"].item()
            if v < best - 1e-6:
                best, best_state, bad = v, {k: t.clone() for k, t in self.student.state_dict().items()}, 0
            else:
                bad += 1
                if bad >= s.loss.patience:
                    break
        self.student.load_state_dict(best_state)
        return best

    def closed_loop_lap(self) -> LapResult:
        """One deterministic standing-start attempt at a lap of the student (at most ``eval_max_ticks`` ticks)."""
        return drive(env_steps(self.env, StudentPolicy(self.student)), laps=1, max_ticks=self.s.eval_max_ticks)

    def record(self, stage: str, data_size: int, val_loss: float) -> None:
        """Drive the stage's closed-loop lap, keep the student if it is the best stage so far (the fastest
        lap; without any lap, the longest drive) and write ``distill.csv``."""
        attempt = self.closed_loop_lap()
        lap = attempt.first_lap
        row = {"stage": stage, "transitions": data_size, "val_loss": val_loss, "lap_time": lap if lap else "",
               "distance": round(attempt.distance, 1), "kept": 0}  # fmt: skip
        if self.best_row is None or _better(row, self.rows[self.best_row]):
            self.best_row = len(self.rows)
            self.best_state = {k: t.clone() for k, t in self.student.state_dict().items()}
        self.rows.append(row)
        for i, r in enumerate(self.rows):
            r["kept"] = int(i == self.best_row)
        print(f"{stage}: {data_size} transitions, validation loss {val_loss:.5f}, "
              + (f"lap {lap:.3f} s" if lap else f"no lap (drove {attempt.distance:.0f} m)"))  # fmt: skip
        table = io.StringIO()
        writer = csv.DictWriter(table, fieldnames=list(row))
        writer.writeheader()
        writer.writerows(self.rows)
        write_text(self.run_dir / "distill.csv", table.getvalue())  # rewritten whole (and atomically) each stage

    # -- stages ------------------------------------------------------------------

    def save_stage(self, iteration: int, aggregate: TensorDict) -> None:
        """``stage/`` (atomic): everything a resumed run needs to go on after ``iteration`` (0 = the BC stage)."""
        with atomic_dir(self.run_dir / STAGE) as tmp:
            torch.save(
                {"iteration": iteration, "student": self.student.state_dict(), "best_state": self.best_state,
                 "best_row": self.best_row, "rows": self.rows, "rng": rng_state()},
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
        set_rng_state(state["rng"])
        print(f"resumed {self.run_dir} after stage {self.rows[-1]['stage']!r}")
        return state["iteration"], TensorDict.load_memmap(folder / "aggregate").clone()

    def run(self, resume: bool = False) -> dict:
        """All stages (after the last finished one when ``resume``); writes ``student.pt`` (the kept
        stage's student) and ``dataset/`` (the whole aggregate)."""
        s = self.s.loss
        try:
            if resume:
                done, aggregate = self.load_stage()
            else:
                aggregate = self.drive(s.demo_steps, learner=False, teacher_prob=1.0, desc="teacher demonstrations")
                self.record("bc", len(aggregate), self.fit(aggregate))
                self.save_stage(0, aggregate)
                done = 0
            for it in range(done + 1, s.iterations + 1 if s.name != "bc" else 1):
                visited = self.drive(s.steps_per_iter, learner=True, teacher_prob=s.mix**it, desc=f"iteration {it}")
                if s.name == "da_rb":
                    keep = critical_states(visited[LEARNER_ACTION], visited[ACTION], s.alpha, s.criterion)
                    visited = visited[keep]
                aggregate = torch.cat([aggregate, visited]) if len(visited) else aggregate
                self.record(f"{s.name} {it}", len(aggregate), self.fit(aggregate))
                self.save_stage(it, aggregate)
            self.student.load_state_dict(self.best_state)
            self.student.save(self.run_dir / "student.pt")
            with atomic_dir(self.run_dir / "dataset") as tmp:
                aggregate.memmap_(tmp)
        finally:
            self.env.close()
        kept = self.rows[self.best_row]["stage"]
        return {"stages": len(self.rows), "kept": kept, "student": str(self.run_dir / "student.pt")}


def _better(row: dict, best: dict) -> bool:
    """A faster lap wins; a lap beats no lap; without laps, the longer drive wins."""
    if row["lap_time"] != "" and best["lap_time"] != "":
        return row["lap_time"] < best["lap_time"]
    if row["lap_time"] != "" or best["lap_time"] != "":
        return row["lap_time"] != ""
    return row["distance"] > best["distance"]
