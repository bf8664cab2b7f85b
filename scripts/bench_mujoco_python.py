"""The Python peer of `cargo bench -p sim --bench physics`: a plain mujoco.mj_step loop.

Usage: python3 scripts/bench_mujoco_python.py SCENE_XML STEPS REPEATS
Prints one line per repeat: `steps_per_second <value>`. Needs `pip install mujoco==3.17.0`.
"""
import sys
import time

import mujoco


def main() -> None:
    path, steps, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    model = mujoco.MjModel.from_xml_path(path)
    assert mujoco.mj_versionString() == "3.17.0", mujoco.mj_versionString()
    for _ in range(repeats):
        data = mujoco.MjData(model)
        start = time.perf_counter()
        for _ in range(steps):
            mujoco.mj_step(model, data)
        elapsed = time.perf_counter() - start
        print(f"steps_per_second {steps / elapsed:.1f}", flush=True)


if __name__ == "__main__":
    main()
