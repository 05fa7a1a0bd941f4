"""Record the notebook's batch: the analytic teacher driving corkscrew through TorcsEnv and the transform stack.

    python experiments/record_batch.py [--steps 512] [--port 3001] [--out experiments/data/teacher_batch]

Writes a memory-mapped TensorDict (TensorDict.load_memmap reads it) of
transitions with TorchRL's keys: ``observation`` (32), ``action`` (2, the
teacher's), ``("next", observation | reward | done | terminated)``.
"""

from __future__ import annotations

import argparse

from torchrl.envs import TransformedEnv

from racer.envs import TorcsEnv
from racer.teacher import Teacher
from racer.transforms import build_transforms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=512)
    parser.add_argument("--port", type=int, default=3001)
    parser.add_argument("--out", default="experiments/data/teacher_batch")
    args = parser.parse_args()
    env = TransformedEnv(TorcsEnv(port=args.port), build_transforms())
    try:
        td = env.rollout(args.steps, Teacher(), break_when_any_done=False)
    finally:
        env.close()
    keep = td.select("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"),
                     ("next", "terminated"))  # fmt: skip
    keep.memmap_(args.out)
    print(f"wrote {len(keep)} transitions to {args.out}")


if __name__ == "__main__":
    main()
