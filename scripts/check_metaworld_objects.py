"""Check that every MetaWorld task's `object` (tasks.yaml) is a body that moves when the expert solves the task.

Runs the scripted expert for one 200-step episode per task without cameras and prints, per task,
the expert's success, how far the chosen body moved (translation in metres, rotation as
1 - |<q0, q1>|), and every other named non-robot body that moved. ~1 minute for all 50 tasks.

    python scripts/check_metaworld_objects.py [--seed 1]
"""

from __future__ import annotations

import argparse

import numpy as np

from mbabench.experts import load_expert
from mbabench.suites import make_env
from mbabench.suites.metaworld import object_body_id
from mbabench.tasks import select_tasks

ROBOT_PREFIXES = ("right_", "rightclaw", "leftclaw", "rightpad", "leftpad", "hand", "mocap", "base", "pedestal",
                  "torso", "head", "screen", "controller")
MOVED_M, MOVED_ROT = 0.005, 1e-4


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    static = []
    for spec in select_tasks(suite="metaworld"):
        env = make_env(spec, render=False)
        model, data = env.unwrapped_metaworld.model, env.unwrapped_metaworld.data
        expert = load_expert(spec)
        obs, _ = env.reset(seed=args.seed)
        body = object_body_id(model, spec)
        names = [model.body(i).name for i in range(model.nbody) if model.body(i).name]
        start = {n: (data.body(n).xpos.copy(), data.body(n).xquat.copy()) for n in names}
        p0, q0 = data.xpos[body].copy(), data.xquat[body].copy()
        successes = 0
        for _ in range(spec.episode_length):
            obs, _, _, truncated, info = env.step(expert.act(obs))
            successes += info["success"]
            if truncated:
                break
        dp, dq = np.linalg.norm(data.xpos[body] - p0), 1 - abs(np.dot(q0, data.xquat[body]))
        others = []
        for n in names:
            if n.startswith(ROBOT_PREFIXES) and not n.startswith("handle"):
                continue
            p, q = start[n]
            mp, mq = np.linalg.norm(data.body(n).xpos - p), 1 - abs(np.dot(q, data.body(n).xquat))
            if mp > MOVED_M or mq > MOVED_ROT:
                others.append(f"{n}({mp:.3f} m, {mq:.1e})")
        moved = dp > MOVED_M or dq > MOVED_ROT
        if not moved:
            static.append(spec.name)
        print(f"{spec.name:26s} {spec.object:20s} success steps {successes:3.0f}  object moved {dp:.3f} m, rot {dq:.1e}"
              f"{'' if moved else '  STATIC'}  | moved bodies: {' '.join(others)}")
        env.close()
    print(f"static objects: {', '.join(static) or 'none'} (expected: reach, reach-wall)")


if __name__ == "__main__":
    main()
