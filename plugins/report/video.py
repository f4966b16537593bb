"""``actionbench eval ... --video``: an MP4 of one protocol episode on the twin, the wrist
camera (what the policy sees, 64x64, scaled up) beside a third-person view, with the
action space, time and outcome stamped on every frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np


class _Recorder:
    """Wraps a TwinRobotIO and grabs a frame pair after every control cycle."""

    def __init__(self, io, size: int = 360):
        import mujoco

        self._io = io
        self.size = size
        self.frames: list[np.ndarray] = []
        self._r = mujoco.Renderer(io.model, size, size)
        self._cam = mujoco.MjvCamera()
        self._cam.lookat[:] = (0.5, 0.0, 0.15)
        self._cam.distance, self._cam.azimuth, self._cam.elevation = 1.3, 140.0, -25.0
        self.label = ""

    def __getattr__(self, name):
        return getattr(self._io, name)

    def wait_for_next_cycle(self) -> None:
        import cv2

        self._io.wait_for_next_cycle()
        self._r.update_scene(self._io.data, self._cam)
        third = self._r.render()
        m = self._io.read()
        if m.image is not None:
            from actionbench.plugins.backends.image_pipeline import preprocess

            wrist = (preprocess(m.image, 64) * 255).astype(np.uint8)
            wrist = cv2.resize(wrist, (self.size, self.size), interpolation=cv2.INTER_NEAREST)
        else:
            wrist = np.zeros_like(third)
        frame = np.concatenate([wrist, third], axis=1)
        t = len(self.frames) * self._io.ctrl_dt
        cv2.putText(frame, f"{self.label}  t={t:4.1f}s", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 2)
        self.frames.append(frame)

    def close(self):
        self._r.close()
        self._io.close()


def record_video(spec, policy, episode, out_path: Path, *, label: str, cfg_eval) -> Path:
    """Run ``policy`` for one protocol ``episode`` on the twin built from ``spec`` and write
    the MP4 to ``out_path``. The caller builds the spec and the policy (``actionbench eval``:
    :func:`~actionbench.plugins.report.reproduce.record_episode_video`), so this module needs
    nothing of the evaluator's."""
    import cv2

    from actionbench.core.provenance import atomic_write_bytes
    from actionbench.plugins.backends.episode_loop import run_protocol_episodes
    from actionbench.plugins.backends.twin_io import TwinRobotIO
    from actionbench.plugins.backends.twin_params import TwinParams

    rec = _Recorder(TwinRobotIO(spec, TwinParams()))
    rec.label = label
    records: list[dict] = []
    try:
        run_protocol_episodes(spec, rec, policy, [episode], records.append, backend="twin", cfg_eval=cfg_eval)
    finally:
        rec.close()
    outcome = "SUCCESS" if records and int(records[0]["success"]) else (records[0]["termination"].upper() if records else "?")
    out_path = Path(out_path)
    tmp = out_path.with_suffix(".tmp.mp4")
    h, w = rec.frames[0].shape[:2]
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (w, h))
    if not writer.isOpened():
        raise RuntimeError(f"OpenCV cannot write MP4 to {tmp}")
    for f in rec.frames + [rec.frames[-1]] * 25:
        f = f.copy()
        cv2.putText(f, outcome, (w - 170, h - 14), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 255, 0) if outcome == "SUCCESS" else (255, 80, 80), 2)
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()
    atomic_write_bytes(out_path, tmp.read_bytes())
    tmp.unlink()
    return out_path
