"""What the twin's wrist frame costs, and which cheaper renders keep the policy's pixels.

    LP_NUM_THREADS=1 taskset -c 1 python benchmarks/twin_render_cost.py [--frames 30]

On ``--frames`` random arm poses and cuboid positions of ``table-real-pick`` (the first at the
home pose), renders the wrist camera in several ways and reports, per way, the wall time per
frame and in how many frames the policy's 64x64 input (``image_pipeline.preprocess``) differs
from the one of the twin's full frame:

- ``twin full``: ``TwinRobotIO._render_full``, the 640x480 frame with the model's 4x
  multisampling (what ``Measurement.image`` gives);
- ``twin crop``: ``TwinRobotIO._render_crop``, the 480x480 centre crop from a framebuffer only
  as wide as the crop's right edge, under the same 640x480 viewport (the policy input's path);
- ``no MSAA``: the full frame with ``vis.quality.offsamples = 0``;
- ``320x240`` / ``160x120``: smaller frames with 4x MSAA (cost only: another image);
- ``square 480x480``: a 480x480 framebuffer and viewport (another projection);
- ``480x480, shifted viewport``: a 480x480 framebuffer under the 640x480 viewport moved left
  by the crop's offset.

``LP_NUM_THREADS=1 taskset -c N`` gives per-core numbers (llvmpipe renders on every core
otherwise). Prints a Markdown table and saves ``benchmarks/results/twin_render_cost-cpu.json``.
Timings only; nothing is asserted.
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/_common.py
os.environ.setdefault("MUJOCO_GL", "egl")

from _common import save, table  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30, help="poses rendered per way (the first is the home pose)")
    ap.add_argument("--repeats", type=int, default=20, help="timed renders per way (at the home pose)")
    a = ap.parse_args(argv)

    import mujoco
    import numpy as np

    from actionbench.core.experiments import load_experiment
    from actionbench.core.provenance import git_sha
    from actionbench.plugins.backends import episode_loop as EL
    from actionbench.plugins.backends.image_pipeline import preprocess
    from actionbench.plugins.backends.twin import TwinParams
    from actionbench.plugins.backends.twin_io import TwinRobotIO
    from actionbench.plugins.report.reproduce import protocol_env_spec

    cfg, _ = load_experiment("table-real-pick")
    spec = protocol_env_spec(cfg, "ee_pose_increment", "twin")
    io = TwinRobotIO(spec, TwinParams())
    model, cam = io.model, io._cam
    w, h = io.params.camera_width, io.params.camera_height
    x0 = (w - h) // 2
    qa, bq = np.asarray(spec.ids["qpos_arm"]), int(spec.ids["qpos_box"])
    rng = np.random.default_rng(0)
    home = EL.home_joints()
    data = mujoco.MjData(model)
    poses = []
    for i in range(a.frames):
        mujoco.mj_resetData(model, data)
        data.qpos[qa] = home + (rng.normal(0, 0.3, 7) if i else 0.0)
        data.qpos[bq:bq + 3] = [rng.uniform(0.45, 0.65), rng.uniform(-0.1, 0.1), 0.03]
        poses.append(data.qpos.copy())

    def renderer(m, height, width):
        r = mujoco.Renderer(m, height=height, width=width)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        return r

    rd = mujoco.MjData(model)

    def draw(r, m, qpos, viewport, read):
        """Render ``qpos`` into ``r``'s framebuffer under ``viewport`` and read back ``read``."""
        rd.qpos[:] = qpos
        mujoco.mj_kinematics(m, rd)
        mujoco.mj_camlight(m, rd)
        r.update_scene(rd, camera=cam)
        r._gl_context.make_current()
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, r._mjr_context)
        mujoco.mjr_render(mujoco.MjrRect(*viewport), r.scene, r._mjr_context)
        out = np.empty((read[3], read[2], 3), np.uint8)
        mujoco.mjr_readPixels(out, None, mujoco.MjrRect(*read), r._mjr_context)
        return np.ascontiguousarray(out[::-1])

    no_msaa = copy.deepcopy(model)
    no_msaa.vis.quality.offsamples = 0
    r_nomsaa, r_sq = renderer(no_msaa, h, w), renderer(model, h, h)
    small = {(320, 240): renderer(model, 240, 320), (160, 120): renderer(model, 120, 160)}
    t_stamp = iter(range(10**9))  # a fresh time stamp per call: the twin's one-frame cache never hits

    ways = {
        "twin full": (lambda q: io._render_full(-next(t_stamp) - 1.0, q)[:, x0:x0 + h], True),
        "twin crop": (lambda q: io._render_crop(-next(t_stamp) - 1.0, q), True),
        "no MSAA": (lambda q: draw(r_nomsaa, no_msaa, q, (0, 0, w, h), (x0, 0, h, h)), True),
        "square 480x480": (lambda q: draw(r_sq, model, q, (0, 0, h, h), (0, 0, h, h)), True),
        "480x480, shifted viewport": (lambda q: draw(r_sq, model, q, (-x0, 0, w, h), (0, 0, h, h)), True),
    }
    for (sw, sh), r in small.items():
        ways[f"{sw}x{sh}"] = ((lambda q, r=r, sw=sw, sh=sh: draw(r, model, q, (0, 0, sw, sh), (0, 0, sw, sh))), False)

    reference = [preprocess(ways["twin full"][0](q), 64) for q in poses]
    rows = []
    for name, (fn, same_image) in ways.items():
        differ = sum(int(not np.array_equal(preprocess(fn(q), 64), ref)) for q, ref in zip(poses, reference)) if same_image else None
        fn(poses[0])
        t = time.perf_counter()
        for _ in range(a.repeats):
            fn(poses[0])
        ms = (time.perf_counter() - t) / a.repeats * 1e3
        rows.append({"render": name, "ms/frame": ms,
                     "frames whose 64x64 input differs": "-" if differ is None else f"{differ}/{len(poses)}"})
    io.close()
    for r in (r_nomsaa, r_sq, *small.values()):
        r.close()
    print(table(rows, ["render", "ms/frame", "frames whose 64x64 input differs"]))
    save("twin_render_cost", {"device": "cpu", "git_sha": git_sha(), "measured": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "frames": a.frames, "repeats": a.repeats, "rows": rows,
                              "lp_num_threads": os.environ.get("LP_NUM_THREADS"),
                              "cpu_affinity": sorted(os.sched_getaffinity(0))})
    return 0


if __name__ == "__main__":
    sys.exit(main())
