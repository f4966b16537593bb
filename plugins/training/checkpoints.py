"""Training checkpoints (full, resumable) and exported policies (small, shippable).

Both are ``.npz`` files (no pickle): every array under its pytree path
(``jax.tree_util.keystr``) plus a ``__meta__`` entry holding JSON.

- A *checkpoint* (``<run>/checkpoints/ckpt_<epoch>_<env_steps>.npz``, ``kind =
  "train_state"``) holds the whole :class:`~actionbench.plugins.training.ppo.TrainState`:
  network params, optimizer state, normalizer statistics, env-step counter, PRNG keys,
  epoch; its meta holds the network config, the config hash and the metric rows so far.
  It is written atomically (temporary file in the same folder, fsync, ``os.replace``,
  fsync of the folder), so a run killed at any moment leaves only whole checkpoints.
- An *exported policy* (``kind = "policy"``) holds only the policy params (float16 by
  default), the ``_prop`` normalizer mean/std (float32) and the network config: all
  :func:`load_inference_fn` needs to act. Shipped policies live at
  :func:`shipped_policy_path` (``plugins/policies/shipped/<task>/<action_space>.npz``, the
  best seed; the runner-up beside it as ``<action_space>.rank2.npz``: :func:`shipped_policies`).
"""

from __future__ import annotations

import io
import json
import os
import re
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from actionbench.core.errors import CheckpointError
from actionbench.core.provenance import atomic_write_bytes

CKPT_DIR = "checkpoints"
POLICY_FILE = "policy.npz"
FORMAT = 1
_META = "__meta__"
_CKPT_RE = re.compile(r"^ckpt_(\d+)_(\d+)\.npz$")
POLICY_PREFIX = ".core.params.policy"
NORM_MEAN = ".core.normalizer_params.mean['_prop']"
NORM_STD = ".core.normalizer_params.std['_prop']"


# -- npz helpers ----------------------------------------------------------------------


def _flatten(tree) -> dict[str, np.ndarray]:
    import jax

    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    out = {}
    for path, leaf in leaves:
        out[jax.tree_util.keystr(path)] = np.asarray(jax.device_get(leaf))
    return out


def _npz_bytes(arrays: dict[str, np.ndarray], meta: dict) -> bytes:
    buf = io.BytesIO()
    payload = {_META: np.frombuffer(json.dumps(meta, sort_keys=True, default=_json_default).encode(), dtype=np.uint8)}
    payload.update(arrays)
    np.savez(buf, **payload)
    return buf.getvalue()


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(str(path), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


_NOT_NPZ = ("not a checkpoint or exported policy: not an .npz archive (empty, truncated, corrupted, "
            "or a file of another kind)")


def _check_file(p: Path) -> None:
    """CheckpointError unless ``p`` is a non-empty regular file that can be opened."""
    try:
        if p.is_dir():
            raise CheckpointError(f"{p}: is a folder; a checkpoint or exported policy file (.npz) is expected here")
        if not p.exists():
            raise CheckpointError(f"{p}: no such checkpoint file")
        if not p.is_file():
            raise CheckpointError(f"{p}: not a regular file (a device, FIFO or socket), not a checkpoint")
        if p.stat().st_size == 0:
            raise CheckpointError(f"{p}: empty file (0 bytes), not a checkpoint or exported policy")
    except OSError as exc:
        raise CheckpointError(f"{p}: cannot read the checkpoint: {exc.strerror or type(exc).__name__}") from None


def _open_npz(path: str | Path, read_arrays: bool) -> tuple[dict[str, np.ndarray], dict]:
    """(arrays, meta) of an .npz, or CheckpointError naming the file and what is wrong. Never
    unpickles: object arrays are refused (``allow_pickle=False``)."""
    import zipfile

    p = Path(path)
    _check_file(p)
    try:
        if not zipfile.is_zipfile(p):
            raise CheckpointError(f"{p}: {_NOT_NPZ}")
        with np.load(p, allow_pickle=False) as z:
            names = list(z.files)
            arrays = {k: z[k] for k in names if k != _META} if read_arrays else {}
            raw = z[_META] if _META in names else None
    except CheckpointError:
        raise
    except OSError as exc:
        raise CheckpointError(f"{p}: cannot read the checkpoint: {exc.strerror or exc}") from None
    except Exception as exc:  # noqa: BLE001 - whatever a corrupted archive raises
        text = str(exc)
        if "pickle" in text.lower() or "object arrays" in text.lower():
            why = "holds an object (pickled) array; actionbench only loads plain numeric arrays"
        elif isinstance(exc, (zipfile.BadZipFile, EOFError)) or "crc" in text.lower():
            why = f"corrupted archive ({type(exc).__name__}: {text[:120]})"
        else:
            why = f"corrupted or not written by actionbench ({type(exc).__name__}: {text[:120]})"
        raise CheckpointError(f"{p}: not a readable checkpoint or exported policy: {why}") from None
    if raw is None:
        raise CheckpointError(f"{p}: not a checkpoint or exported policy written by actionbench (no {_META} entry)")
    try:
        meta = json.loads(bytes(np.asarray(raw, dtype=np.uint8)).decode())
    except (ValueError, TypeError, UnicodeDecodeError, RecursionError):
        raise CheckpointError(f"{p}: corrupted checkpoint: its {_META} entry is not JSON") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{p}: corrupted checkpoint: its {_META} entry is not a JSON object")
    return arrays, meta


def read_npz(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """All arrays and the meta dict of a checkpoint or exported policy (CheckpointError for a
    file that is not one)."""
    return _open_npz(path, True)


def read_meta(path: str | Path) -> dict:
    return _open_npz(path, False)[1]


# -- train-state checkpoints ----------------------------------------------------------


def segment_spans(segments, key: str, end: float) -> list[tuple[float, float]]:
    """(start, stop) of each training segment of a checkpoint's or manifest's ``segments``
    (one per process that trained the run) along ``key`` (``from_env_step`` or ``from_wall_s``):
    from its own value to the next segment's, the last one's to ``end`` (the run's env steps or
    wall time)."""
    starts = [float(seg.get(key) or 0) for seg in segments]
    return list(zip(starts, starts[1:] + [float(end)]))


def checkpoint_name(epoch: int, env_steps: int) -> str:
    return f"ckpt_{int(epoch):04d}_{int(env_steps):012d}.npz"


def list_checkpoints(ckpt_dir: str | Path) -> list[Path]:
    """Complete checkpoints in a folder, oldest first (temporary files are ignored)."""
    d = Path(ckpt_dir)
    if not d.is_dir():
        return []
    found = []
    for p in d.iterdir():
        m = _CKPT_RE.match(p.name)
        if m:
            found.append((int(m.group(1)), int(m.group(2)), p))
    return [p for _, _, p in sorted(found)]


def _checkpoint_name_parts(path: str | Path) -> tuple[int, int]:
    m = _CKPT_RE.match(Path(path).name)
    if not m:
        raise ValueError(f"{path}: not a checkpoint file name (ckpt_<epoch>_<env_steps>.npz)")
    return int(m.group(1)), int(m.group(2))


def checkpoint_epoch(path: str | Path) -> int:
    """The epoch a checkpoint file holds, from its name (``ckpt_<epoch>_<env_steps>.npz``)."""
    return _checkpoint_name_parts(path)[0]


def checkpoint_env_steps(path: str | Path) -> int:
    """The env steps a checkpoint file holds, from its name (``ckpt_<epoch>_<env_steps>.npz``)."""
    return _checkpoint_name_parts(path)[1]


def latest_checkpoint(ckpt_dir: str | Path) -> Optional[Path]:
    ckpts = list_checkpoints(ckpt_dir)
    return ckpts[-1] if ckpts else None


def clean_temporaries(ckpt_dir: str | Path) -> int:
    """Remove temporary files a killed writer left behind; returns how many."""
    d = Path(ckpt_dir)
    n = 0
    if d.is_dir():
        for p in d.iterdir():
            if p.name.startswith(".") and p.name.endswith(".tmp"):
                p.unlink(missing_ok=True)
                n += 1
    return n


def save_train_state(ckpt_dir: str | Path, state, meta: dict, *, keep: int = 2) -> Path:
    """Write ``state`` atomically as the next checkpoint; keep the newest ``keep``."""
    d = Path(ckpt_dir)
    d.mkdir(parents=True, exist_ok=True)
    epoch = int(state.epoch)
    env_steps = int(state.env_steps)
    meta = {**meta, "kind": "train_state", "format": FORMAT, "epoch": epoch, "env_steps": env_steps}
    path = d / checkpoint_name(epoch, env_steps)
    atomic_write_bytes(path, _npz_bytes(_flatten(state), meta))
    _fsync_dir(d)
    if keep > 0:
        for old in list_checkpoints(d)[:-keep]:
            old.unlink(missing_ok=True)
    return path


def load_train_state(path: str | Path, template):
    """Restore a checkpoint into the structure of ``template`` (a fresh TrainState).

    Every leaf is matched by its pytree path, shape and dtype; a mismatch (another
    network, another number of envs or devices) raises ``ValueError`` naming the leaf.
    Returns ``(state, meta)``.
    """
    arrays, meta = read_npz(path)
    if meta.get("kind") != "train_state":
        raise CheckpointError(f"{path}: not a training checkpoint (kind={meta.get('kind')!r})")
    return _unflatten_like(template, arrays, path, "checkpoint"), meta


def _unflatten_like(template, arrays: dict[str, np.ndarray], src, what: str, *, cast=None):
    """``arrays`` (keyed by pytree path) as a pytree shaped like ``template``.

    Every leaf must be there with the template's shape; without ``cast`` also with its
    dtype and no extra leaves (an exact restore); with ``cast`` the stored values are
    converted (float16 exported policies) and extra keys are ignored."""
    import jax
    import jax.numpy as jnp

    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    out = []
    for p, leaf in leaves:
        name = jax.tree_util.keystr(p)
        if name not in arrays:
            raise CheckpointError(f"{src}: {what} has no leaf {name}")
        a = np.asarray(arrays[name])
        if cast is not None:
            a = a.astype(cast)
        ref = np.asarray(jax.device_get(leaf))
        ref_shape, ref_dtype = ref.shape, ref.dtype
        if a.shape != ref_shape or (cast is None and a.dtype != ref_dtype):
            raise CheckpointError(f"{src}: {what} leaf {name} is {a.dtype}{list(a.shape)}, expected {ref_dtype}{list(ref_shape)}")
        out.append(jnp.asarray(a))
    if cast is None:
        extra = set(arrays) - {jax.tree_util.keystr(p) for p, _ in leaves}
        if extra:
            raise CheckpointError(f"{src}: {what} has leaves the current state lacks: {sorted(extra)[:3]}")
    return jax.tree_util.tree_unflatten(treedef, out)


# -- exported policies ----------------------------------------------------------------


def source_sha256(path: str | Path) -> str:
    """sha256 of the file :func:`resolve_source` finds for ``path``: a policy's identity by
    content (a shipped policy is replaced in place when a longer run lands)."""
    import hashlib

    return hashlib.sha256(resolve_source(path).read_bytes()).hexdigest()


def resolve_source(path: str | Path) -> Path:
    """The checkpoint or policy file that :func:`load_inference_fn` loads for ``path``: the
    file itself, or a run folder's ``policy.npz``, else its latest checkpoint."""
    p = Path(path)
    try:
        if p.is_file():
            return p
        if p.is_dir():
            if (p / POLICY_FILE).is_file():
                return p / POLICY_FILE
            for d in (p / CKPT_DIR, p):
                c = latest_checkpoint(d)
                if c is not None:
                    return c
            raise CheckpointError(f"{p}: no {POLICY_FILE} and no checkpoint (checkpoints/ckpt_*.npz) in this folder")
        if p.exists():
            raise CheckpointError(f"{p}: not a regular file (a device, FIFO or socket), not a checkpoint")
    except OSError as exc:
        raise CheckpointError(f"{p}: cannot read the checkpoint: {exc.strerror or type(exc).__name__}") from None
    raise CheckpointError(f"{p}: no such checkpoint file or folder")


def export_policy(run_dir: str | Path, out_file: str | Path, dtype=np.float16, *, extra_meta: Optional[dict] = None) -> Path:
    """Write the policy of a run's latest checkpoint (or of a given checkpoint file) to
    ``out_file``: policy params cast to ``dtype``, the ``_prop`` normalizer (float32) and
    the network config. Returns ``out_file``."""
    src = Path(run_dir)
    if src.is_dir():
        c = latest_checkpoint(src / CKPT_DIR) or latest_checkpoint(src)
        if c is None:
            raise FileNotFoundError(f"{src}: no checkpoint to export")
        src = c
    arrays, meta = read_npz(src)
    if meta.get("kind") != "train_state":
        raise ValueError(f"{src}: not a training checkpoint")
    dtype = np.dtype(dtype)
    out: dict[str, np.ndarray] = {}
    for k, v in arrays.items():
        if k.startswith(POLICY_PREFIX):
            name = "policy" + k[len(POLICY_PREFIX):]
            out[name] = v.astype(dtype) if np.issubdtype(v.dtype, np.floating) else v
    if not out:
        raise ValueError(f"{src}: no policy params found")
    out["normalizer/mean"] = arrays[NORM_MEAN].astype(np.float32)
    out["normalizer/std"] = arrays[NORM_STD].astype(np.float32)
    pmeta = {
        "kind": "policy",
        "format": FORMAT,
        "dtype": dtype.name,
        "network": meta["network"],
        "source": {k: meta.get(k) for k in ("experiment", "config_hash", "task", "action_space", "seed", "epoch", "env_steps")},
        "final_eval": (meta.get("rows") or [{}])[-1],
        **(extra_meta or {}),
    }
    out_file = Path(out_file)
    atomic_write_bytes(out_file, _npz_bytes(out, pmeta))
    return out_file


def expected_observation_size(cfg) -> dict[str, tuple[int, ...]]:
    """The observation shapes the env of ``cfg`` gives a policy, without building it: the
    wrist image (``robot.image_size``) and the task's ``_prop`` (its length from one call of
    the task's array-API ``proprio`` on NumPy zeros)."""
    from actionbench.core.registry import get_registry
    from actionbench.core.task import SceneState

    task = get_registry().get("task", cfg.task.kind)(cfg.task)
    z3, no = np.zeros(3), np.zeros((), bool)
    scene = SceneState(q=np.zeros(7), qd=np.zeros(7), qacc=np.zeros(7), finger_width=np.zeros(()), tcp_pos=z3,
                       gripper_pos=z3, box_pos=z3, box_rot=np.eye(3), floor_contact=no, left_pad_box=no,
                       right_pad_box=no, hand_box=no, arm_box=no, self_contact=no, base_pos=z3, cam_pos=z3, cam_rot=np.eye(3))
    prop = np.asarray(task.proprio(scene, np.zeros(task.action_dim), no, np.zeros(15)))
    side = int(cfg.robot.image_size)
    return {"pixels/view_0": (side, side, 3), "_prop": tuple(prop.shape)}


def check_policy_fits(path: str | Path, cfg, action_space: str) -> Path:
    """The file :func:`load_inference_fn` would load for ``path``, after checking, from its
    meta alone (no jax, no env), that it is a readable policy or checkpoint trained for
    ``cfg``'s task and ``action_space`` with the observation shapes and action size the env
    gives; else :class:`CheckpointError` naming the file and what differs. Run before any
    env is built, so a wrong policy fails in a second, not after the scene compiled."""
    from actionbench.core.registry import get_registry

    src = resolve_source(path)
    flat, _, _, meta = _load_policy_arrays(src)
    source = meta.get("source") if meta.get("kind") == "policy" else meta
    source = source if isinstance(source, dict) else {}
    task, space = source.get("task"), source.get("action_space")
    if task is not None and task != cfg.task.kind:
        raise CheckpointError(f"{src}: a policy for task {task!r}, not {cfg.task.kind!r} (experiment {cfg.id}); "
                              f"pass a {cfg.task.kind} policy")
    if space is not None and space != action_space:
        raise CheckpointError(f"{src}: trained with action space {space!r}, not {action_space!r}; pass "
                              f"--action-space {space} or a {action_space} policy")
    net = meta["network"]
    want_actions = get_registry().get("task", cfg.task.kind).action_dim
    try:
        got_actions = int(net.get("action_size"))
        got_obs = {str(k): tuple(int(d) for d in v) for k, v in net["observation_size"].items()}
    except (TypeError, ValueError):
        raise CheckpointError(f"{src}: its network description (meta 'network') is malformed") from None
    if got_actions != want_actions:
        raise CheckpointError(f"{src}: the policy acts with {got_actions} components, task {cfg.task.kind} takes "
                              f"{want_actions}")
    want_obs = expected_observation_size(cfg)
    for key, shape in want_obs.items():
        if key in got_obs and got_obs[key] != shape:
            raise CheckpointError(f"{src}: the policy expects observation {key!r} of shape {list(got_obs[key])}, "
                                  f"experiment {cfg.id} gives {list(shape)}")
    missing = sorted(set(got_obs) - set(want_obs))
    if missing:
        raise CheckpointError(f"{src}: the policy reads observation {missing[0]!r}, which experiment {cfg.id} does not give "
                              f"(it gives {', '.join(sorted(want_obs))})")
    return src


#: plugins/policies/shipped/, found from this file's place in the package (installed or not)
#: rather than by importing the policies package, which imports this module
SHIPPED_ROOT = Path(__file__).resolve().parents[1] / "policies" / "shipped"
#: seeds shipped per (task, action space): the paper evaluates the top two by final return
SHIPPED_SEEDS = 2
#: every shipped policy of both tasks together stays under this (10 MiB)
SHIPPED_MAX_BYTES = 10 * 2**20


def shipped_policy_path(task: str, action_space: str, rank: int = 1, root: Optional[Path] = None) -> Path:
    """Where the shipped policy of (task, action space) ranked ``rank`` by final return lives:
    ``<task>/<action_space>.npz`` for the best seed (the one every single-policy caller
    uses), ``<task>/<action_space>.rank<k>.npz`` for the k-th. The rank is the file name
    (which seed it is, the file's meta ``source.seed``), so a re-ranking renames files and
    never rewrites one: a policy keeps its bytes, hence its identity, whatever its rank.
    ``root``: another shipped folder (default :data:`SHIPPED_ROOT`)."""
    if isinstance(rank, bool) or not isinstance(rank, int) or rank < 1:
        raise ValueError(f"rank {rank!r}: a shipped policy's rank is an integer >= 1")
    name = f"{action_space}.npz" if rank == 1 else f"{action_space}.rank{rank}.npz"
    return Path(root if root is not None else SHIPPED_ROOT) / task / name


def shipped_policies(task: str, action_space: str, root: Optional[Path] = None) -> list[Path]:
    """Every shipped policy of (task, action space), best first ([] if none). A gap in the
    ranks (a ``.rank3.npz`` without a ``.rank2.npz``) is a CheckpointError naming the folder."""
    folder = Path(root if root is not None else SHIPPED_ROOT) / task
    ranks = []
    for p in folder.glob(f"{action_space}.*npz"):
        m = re.fullmatch(re.escape(action_space) + r"(?:\.rank(\d+))?\.npz", p.name)
        if m:
            ranks.append(int(m.group(1) or 1))
    ranks.sort()
    if ranks != list(range(1, len(ranks) + 1)):
        raise CheckpointError(f"{folder}: the shipped {action_space} policies have ranks {ranks}; expected 1 to {len(ranks)} "
                              f"({action_space}.npz, then {action_space}.rank2.npz, ...)")
    return [shipped_policy_path(task, action_space, k, root) for k in ranks]


def shipped_counterpart(recorded: str | Path, root: Optional[Path] = None) -> Optional[Path]:
    """This checkout's file for a path recorded under some checkout's shipped folder
    (``.../policies/shipped/<task>/<file>``, as manifests and summaries written on another host
    hold it), whether or not it exists; None for a path outside a shipped folder."""
    parts = Path(recorded).parts
    at = [i for i, part in enumerate(parts[:-1]) if part == "shipped"]
    if not at or at[-1] < 1 or parts[at[-1] - 1] != "policies":
        return None
    return Path(root if root is not None else SHIPPED_ROOT).joinpath(*parts[at[-1] + 1:])


def _load_policy_arrays(src: Path):
    arrays, meta = read_npz(src)
    kind = meta.get("kind")
    if kind == "policy":
        prefix, names = "policy", ("normalizer/mean", "normalizer/std")
    elif kind == "train_state":
        prefix, names = POLICY_PREFIX, (NORM_MEAN, NORM_STD)
    else:
        raise CheckpointError(f"{src}: neither a policy nor a training checkpoint (kind={kind!r})")
    missing = [n for n in names if n not in arrays]
    if missing:
        raise CheckpointError(f"{src}: {kind} file lacks the array {missing[0]!r} (corrupted or not written by actionbench)")
    if not isinstance(meta.get("network"), dict) or not isinstance(meta["network"].get("observation_size"), dict):
        raise CheckpointError(f"{src}: {kind} file has no network description (meta 'network'); not written by actionbench")
    params = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
    if not params:
        raise CheckpointError(f"{src}: {kind} file holds no policy parameters")
    mean, std = arrays[names[0]], arrays[names[1]]
    if not (np.issubdtype(mean.dtype, np.floating) and np.issubdtype(std.dtype, np.floating)):
        raise CheckpointError(f"{src}: the observation normalizer is {mean.dtype}/{std.dtype}, not floating point")
    return params, np.asarray(mean, np.float32), np.asarray(std, np.float32), meta


def load_policy_params(src: Path):
    """(networks, normalizer state, float32 policy parameters, meta) of an exported policy
    or a training checkpoint ``src`` (a resolved file): what a brax inference function is
    made from (``ppo_networks.make_inference_fn(networks)((normalizer, params))``)."""
    import jax
    import jax.numpy as jnp
    from brax.training import types
    from brax.training.acme import running_statistics

    from .ppo import make_networks

    flat, mean, std, meta = _load_policy_arrays(src)
    netcfg = meta["network"]
    try:
        net = make_networks(netcfg)
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{src}: its network description (meta 'network') is not one actionbench builds: "
                              f"{type(exc).__name__}: {exc}") from None
    params = _unflatten_like(net.policy_network.init(jax.random.PRNGKey(0)), flat, src, "policy", cast=np.float32)
    key_name = netcfg.get("policy_obs_key", "_prop")
    norm = running_statistics.RunningStatisticsState(
        mean={key_name: jnp.asarray(mean)}, std={key_name: jnp.asarray(std)},
        count=types.UInt64(hi=0, lo=0), summed_variance={key_name: jnp.zeros_like(jnp.asarray(mean))},
    )
    return net, norm, params, meta


def load_inference_fn(path, deterministic: bool = True, *, seed: int = 0) -> Callable[[dict], np.ndarray]:
    """``fn(obs) -> action`` for one unbatched NumPy observation
    ``{"pixels/view_0": (H, W, 3) float32 in [0, 1] (uint8 is scaled), "_prop": (P,)}``,
    returning a float32 action in [-1, 1]^A. ``path``: an exported policy, a checkpoint
    file, or a run folder (its ``policy.npz``, else its latest checkpoint).
    ``deterministic=False`` samples with an internal key stream from ``seed``."""
    if path is None:
        raise ValueError(
            "no checkpoint path given: pass an exported policy (.npz), a checkpoint or a run folder; "
            "shipped policies are at actionbench.plugins.training.checkpoints.shipped_policy_path(task, action_space)"
        )
    import jax
    import jax.numpy as jnp
    from brax.training.agents.ppo import networks as ppo_networks

    src = resolve_source(path)
    net, norm, params, meta = load_policy_params(src)
    netcfg = meta["network"]
    make_policy = ppo_networks.make_inference_fn(net)
    policy = make_policy((norm, params), deterministic=deterministic)
    act = jax.jit(lambda obs, k: policy(obs, k)[0])
    shapes = {k: tuple(v) for k, v in netcfg["observation_size"].items()}
    state = {"key": jax.random.PRNGKey(seed)}

    def run(obs: dict, batched: bool):
        """Actions for one observation (``batched=False``) or N (a leading N axis).
        float32 NumPy inputs go to the jitted policy as they are (the same arrays ``jnp.asarray``
        made of them, without dispatches per step)."""
        arrays = {}
        for k, shape in shapes.items():
            if k not in obs:
                raise ValueError(f"observation lacks {k!r} (has {sorted(obs)})")
            v = obs[k]
            if not (isinstance(v, np.ndarray) and v.dtype == np.float32):
                v = jnp.asarray(v)
                if v.dtype == jnp.uint8:
                    v = v.astype(jnp.float32) / 255.0
                v = v.astype(jnp.float32)
            if (tuple(v.shape[1:]) if batched else tuple(v.shape)) != shape:
                want = f"(N, *{shape})" if batched else f"{shape}"
                raise ValueError(f"observation {k!r} has shape {tuple(v.shape)}, the policy expects {want}")
            arrays[k] = v if batched else v[None]
        if deterministic:  # the key is not used: no split per step (the actions are the same)
            key = state["key"]
        else:
            state["key"], key = jax.random.split(state["key"])
        return act(arrays, key)

    def fn(obs: dict) -> np.ndarray:
        return np.asarray(run(obs, False), dtype=np.float32)[0]

    def batch(obs: dict) -> np.ndarray:
        """(N, A) actions for a batch of N observations (same keys, leading N axis)."""
        return np.asarray(run(obs, True), dtype=np.float32)

    fn.batch = batch  # type: ignore[attr-defined]
    fn.meta = meta  # type: ignore[attr-defined]
    fn.source = src  # type: ignore[attr-defined]
    return fn


def file_size(path: str | Path) -> int:
    return Path(path).stat().st_size

