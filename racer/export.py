"""``python -m racer.export RUN OUT``: a residual SAC run's policy as one student checkpoint.

    python -m racer.export outputs/train/2026-12-21_14-00-00 pretrained/corkscrew.pt            # its last weights
    python -m racer.export outputs/train/2026-12-21_14-00-00 best.pt --weights best             # best_policy.pt's

The file holds the run's base with the residual's mean on it, base(s) + delta * tanh(mu(s))
(:func:`racer.models.residual.residual_student`; format ``racer.student/2``), its aids and its observation's
layout, so ``python -m racer.evaluate policy=checkpoint checkpoint=OUT`` drives it as ``policy=run run=RUN``
drives the run (the preview's track model is built by a warm-up lap where none is cached), without the run folder.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from racer.errors import exit_on_error


@exit_on_error
def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(prog="python -m racer.export", description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="the folder of a racer.train residual_sac run")
    parser.add_argument("out", type=Path, help="the student checkpoint to write (written atomically)")
    parser.add_argument("--weights", choices=("last", "best"), default="last",
                        help="the run's last checkpoint (default) or its best evaluation's best_policy.pt")  # fmt: skip
    args = parser.parse_args(argv)
    from racer.models.residual import residual_student
    from racer.training.run_policy import RunPolicy

    policy = RunPolicy(args.run, args.weights)
    if policy.settings.loss.name != "residual_sac":
        raise ValueError(f"{args.run} is a {policy.settings.loss.name} run; racer.export writes a residual_sac run's "
                         "policy (a student already is a checkpoint: its run's student.pt)")  # fmt: skip
    student = residual_student(policy.actor, policy.settings.loss.delta)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    student.save(args.out)
    print(f"wrote {args.out}: {args.run}'s {args.weights} weights on its base, {student.obs_dim} inputs "
          f"({student.observation.to_dict()})")  # fmt: skip
    return args.out


if __name__ == "__main__":
    main()
