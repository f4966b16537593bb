"""Inputs of the benchmarks (benchmarks/*.py), the probes (benchmarks/probes/*.py) and the
ablation (``actionbench ablate``) that decide what a figure means.

The benchmarks themselves run on the GPU and assert no speed; what is tested here is that
the actions they feed are the ones their tables say."""

from pathlib import Path

import numpy as np
import pytest
from _scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


def _load(name, folder="benchmarks"):
    return load_script(f"{folder}/{name}.py", f"_bench_{name}")


@pytest.fixture(scope="module")
def env_throughput():
    return _load("env_throughput")


def test_zero_actions_hold_the_arm(env_throughput):
    a = env_throughput.make_actions("zero", n=3, size=8, steps=5)
    assert np.asarray(a).shape == (3, 8) and not np.asarray(a).any()


def test_uniform_actions_are_fresh_each_step_and_shared_across_action_spaces(env_throughput):
    pick = env_throughput.make_actions("uniform", n=3, size=8, steps=5)
    push = env_throughput.make_actions("uniform", n=3, size=7, steps=5)
    assert len(pick) == len(push) == 6  # one per timed step, plus the warm-up
    stacked = np.stack([np.asarray(x) for x in pick])
    assert stacked.shape == (6, 3, 8)
    assert stacked.min() >= -1.0 and stacked.max() <= 1.0 and stacked.std() > 0.3
    assert not np.allclose(stacked[0], stacked[1])  # a moving arm, not one action repeated
    # a 7-D space reads the leading 7 of the same draws: both spaces see the same numbers
    np.testing.assert_array_equal(np.stack([np.asarray(x) for x in push]), stacked[..., :7])


def test_unknown_action_kind_is_refused(env_throughput):
    with pytest.raises(ValueError, match="zero, uniform"):
        env_throughput.make_actions("random", n=1, size=8, steps=1)


def test_timed_feeds_each_step_its_own_action(env_throughput):
    seen = []

    def fn(state, action):
        seen.append(action)
        return state + 1

    actions = [np.full(2, i) for i in range(4)]
    env_throughput.timed(fn, 0, actions, steps=3)
    assert [int(a[0]) for a in seen] == [0, 1, 2, 3]
    seen.clear()
    env_throughput.timed(fn, 0, actions[0], steps=3)  # one array: the same every step
    assert len(seen) == 4 and all(a is actions[0] for a in seen)


def test_state_difference_names_the_leaf_of_the_largest_difference(env_throughput):
    """The graph-mode comparison says how far two states differ and in which field, so an
    integer index that differs by thousands is not read as a physics difference."""
    a = {"qpos": np.array([0.0, 1.0]), "contact": {"geom": np.array([3, 4], dtype=np.int32)}}
    b = {"qpos": np.array([0.0, 1.5]), "contact": {"geom": np.array([3, 9], dtype=np.int32)}}
    assert env_throughput.state_difference(a, a) == (0.0, "")
    assert env_throughput.state_difference(a, b) == (5.0, "['contact']['geom']")
    nan = {"qpos": np.array([np.nan, 1.0]), "contact": {"geom": np.array([3, 4], dtype=np.int32)}}
    assert env_throughput.state_difference(a, nan) == (float("inf"), "['qpos']")


def test_compare_order_alternates_so_no_space_always_runs_first(env_throughput):
    order = env_throughput.compare_order(["a", "b"], repeats=3)
    assert len(order) == 3 * 2 * 2  # every (space, actions) pair once a round
    rounds = [[(s, k) for r, s, k in order if r == i] for i in range(3)]
    assert rounds[0] == [("a", "zero"), ("a", "uniform"), ("b", "zero"), ("b", "uniform")]
    assert rounds[1] == rounds[0][::-1] and rounds[2] == rounds[0]
    with pytest.raises(ValueError, match="--repeats"):
        env_throughput.compare_order(["a"], repeats=0)


def test_per_space_summary_takes_the_median_and_compares_within_one_kind(env_throughput):
    t = [{"action_space": s, "worlds": 100, "actions": k, "ms_per_step": ms}
         for s, k, ms in [("v", "zero", 10.0), ("v", "zero", 30.0), ("v", "zero", 11.0),
                          ("dx", "zero", 12.0), ("dx", "zero", 13.0), ("dx", "zero", 14.0),
                          ("v", "uniform", 20.0), ("dx", "uniform", 18.0)]]
    rows = {(r["action_space"], r["actions"]): r for r in env_throughput.summarize_per_space(t)}
    v, dx = rows[("v", "zero")], rows[("dx", "zero")]
    assert (v["ms_per_step"], v["ms_per_step_min"], v["ms_per_step_max"], v["repeats"]) == (11.0, 10.0, 30.0, 3)
    assert v["env_steps_per_s"] == pytest.approx(100 / 11e-3)  # from the median, not the mean
    assert v["added_ms_vs_fastest"] == 0 and dx["added_ms_vs_fastest"] == pytest.approx(2.0)
    # uniform is compared with uniform only: dx is the fastest there
    assert rows[("dx", "uniform")]["added_ms_vs_fastest"] == 0
    assert rows[("v", "uniform")]["added_ms_vs_fastest"] == pytest.approx(2.0)


@pytest.fixture(scope="module")
def ablation():
    from actionbench.plugins.report import ablation

    return ablation


def test_ablation_variants_change_what_they_say(ablation):
    """protocol: the evaluation's scale and the measured base (what reproduce gives the twin);
    training: the training action space (what it gives the sim backend); scale: the
    training scale with the measured base."""
    from actionbench.core.experiments import load_experiment
    from actionbench.plugins.report.reproduce import protocol_env_spec

    cfg, _ = load_experiment("table-real-push")
    space = "ee_pose_velocity"
    got = {w: ablation.variant_spec(cfg, space, w).action_space.params for w in ("protocol", "scale", "training")}
    assert got["protocol"] == protocol_env_spec(cfg, space, "twin").action_space.params
    assert got["training"] == protocol_env_spec(cfg, space, "sim").action_space.params
    assert (got["protocol"].scale, got["protocol"].base) == (cfg.evaluation.action_scales[space], "measured")
    assert (got["scale"].scale, got["scale"].base) == (got["training"].scale, "measured")
    assert got["training"].base != "measured"


def test_ablation_sim_actuators_are_the_configs_actuator_gains(ablation):
    from actionbench.core.config import load_config
    from actionbench.core.experiments import load_experiment
    from actionbench.plugins.backends.twin_io import TwinRobotIO

    cfg, path = load_experiment("table-real-pick")
    b = load_config(path, ablation.sim_actuator_overrides(cfg)).evaluation.backend
    assert b.kind == "twin"
    assert b.impedance_k == cfg.robot.position_actuator.kp and b.impedance_d == cfg.robot.position_actuator.kv
    assert b.velocity_kv == cfg.robot.velocity_actuator.kv
    before = TwinRobotIO.arm_passive_damping
    with ablation.passive_joint_damping(keep=True):
        assert TwinRobotIO.arm_passive_damping is None  # the model's joint damping stays on
    assert TwinRobotIO.arm_passive_damping == before


def test_benchmark_speed_variants_are_the_configs_their_names_say():
    """Every encoder variant the speed benchmarks accept (encoder_variants.py, the breakdown,
    train_throughput.py's ``ours:N:<variant>`` parts) is a valid config override set, and
    sets exactly the options its name says: a typo in a variant's overrides would otherwise
    surface only on the GPU, as a refused part."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from _common import ENCODER_VARIANTS

    from actionbench.core.experiments import load_experiment

    throughput = _load("train_throughput")
    encoders = _load("encoder_variants")
    assert set(encoders.VARIANTS) <= set(ENCODER_VARIANTS)
    expected_fusion = {"fused": "grouped", "fusedbd": "block_diagonal"}
    for name in encoders.VARIANTS:  # what encoder_variants.py builds each row from
        assert encoders.variant_ppo("fig-pick-sim", name).encoder_fusion == expected_fusion.get(name.split("-")[0], "none"), name
    for name, overrides in ENCODER_VARIANTS.items():
        ppo = load_experiment("fig-pick-sim", overrides)[0].ppo
        assert ppo.conv_dtype == ("bfloat16" if name.endswith("bfloat16") else "float32"), name
        assert ppo.conv1_space_to_depth == ("s2d" in name), name
        assert ppo.encoder_fusion == expected_fusion.get(name.split("-")[0], "none"), name
    for name, overrides in throughput.VARIANTS.items():
        load_experiment("fig-pick-sim", overrides)  # raises on an invalid override
    assert load_experiment("fig-pick-sim", throughput.VARIANTS["fusebd"])[0].ppo.encoder_fusion == "block_diagonal"
    assert load_experiment("fig-pick-sim", throughput.VARIANTS["fuse"])[0].ppo.encoder_fusion == "grouped"
    # the defaults are both exact rewrites; "paper" is brax's networks as the paper trains them
    default = load_experiment("fig-pick-sim")[0].ppo
    assert default.conv1_space_to_depth and default.encoder_fusion == "block_diagonal" and default.conv_dtype == "float32"
    paper = load_experiment("fig-pick-sim", throughput.VARIANTS["paper"])[0].ppo
    assert not paper.conv1_space_to_depth and paper.encoder_fusion == "none" and paper.conv_dtype == "float32"


def test_playground_part_gets_its_own_time_limit():
    """train_throughput.py: a playground part runs under --playground-timeout (its compile on a
    fresh machine outlasts the 150 s an ours part gets), ours parts under --part-timeout, both
    capped by what the budget has left; without either, an even share."""
    from types import SimpleNamespace

    tt = _load("train_throughput")
    a = SimpleNamespace(part_timeout=150.0, playground_timeout=300.0)
    assert tt.part_limit("playground:1024", a, left=400, share=100) == 300
    assert tt.part_limit("ours:1024:bf16s2d", a, left=400, share=100) == 150
    assert tt.part_limit("playground:1024", a, left=200, share=100) == 200
    assert tt.part_limit("playground:1024", SimpleNamespace(part_timeout=150.0, playground_timeout=None), 400, 100) == 150
    assert tt.part_limit("ours:1024", SimpleNamespace(part_timeout=None, playground_timeout=None), 400, 100) == 100


def test_throughput_parts_parse_envs_batched_seeds_and_variants():
    """train_throughput.py's part names: ``ours:N[xK][:variant+...]`` (K batched seeds),
    ``playground:N``; anything else stops before a GPU second is spent."""
    tt = _load("train_throughput")
    assert tt.parse_part("ours:1024") == ("ours", 1024, 1, [])
    assert tt.parse_part("ours:1024x4:s2d+fusebd") == ("ours", 1024, 4, tt.VARIANTS["s2d"] + tt.VARIANTS["fusebd"])
    assert tt.parse_part("playground:1024") == ("playground", 1024, 1, [])
    for bad in ("playground:1024x2", "ours:1024x:s2d", "ours:10x24x2", "ours:1024:nope", "ours:0", "mine:1024"):
        with pytest.raises(SystemExit, match="part"):
            tt.parse_part(bad)


def test_twin_float_sensitivity_sets_only_the_isa_cap():
    flags = _load("twin_float_sensitivity", "benchmarks/probes").xla_flags
    assert flags("", "native") == ""
    assert flags("--xla_force_host_platform_device_count=2", "AVX2") == (
        "--xla_force_host_platform_device_count=2 --xla_cpu_max_isa=AVX2")
    assert flags("--xla_cpu_max_isa=AVX --foo=1", "native") == "--foo=1"  # a cap from outside is replaced
    assert flags("--xla_cpu_max_isa=AVX", "SSE4_2") == "--xla_cpu_max_isa=SSE4_2"


def test_ablation_variant_selection_and_table(ablation, tmp_path):
    """``actionbench ablate``'s variant list (``--no-sim``, ``--variant I``) and its report table:
    one row per variant, the task's headline column, the numbers in the CSV."""
    from actionbench.core.errors import ActionbenchError
    from actionbench.core.experiments import load_experiment
    from actionbench.plugins.report.tables import write_table

    assert ablation.select_variants() == ablation.TWIN_VARIANTS + ablation.SIM_VARIANTS
    assert all(v[1] == "twin" for v in ablation.select_variants(no_sim=True))
    assert [v[0] for v in ablation.select_variants([0, 8])] == ["twin (protocol)", "sim (training action space)"]
    with pytest.raises(ActionbenchError, match="0-8"):
        ablation.select_variants([9])

    rows = [{"termination": "success", "success": 1, "jerk_mean": 17.0, "cube_collision_steps": 3},
            {"termination": "timeout", "success": 0, "jerk_mean": 19.0, "cube_collision_steps": 5}]
    s = ablation.summarize(rows, "PandaPickCuboid")
    assert s["success_mean"] == 0.5 and s["terminations"] == {"success": 1, "timeout": 1} and s["headline"] == "success_mean"
    s.update(variant="twin (protocol)", scale=0.2, base=None)
    cfg, _ = load_experiment("table-real-pick")
    t = ablation.ablation_table(cfg, "joint_velocity", [s], manifest="m.json")
    paths = write_table(t, tmp_path)
    md = paths["ablation-joint_velocity.md"].read_text()
    assert "| twin (protocol) | 0.2 | – | 2 | 50.0 |" in md and "success 1, timeout 1" in md
    assert "success_mean" in paths["ablation-joint_velocity.csv"].read_text().splitlines()[0]
    push, _ = load_experiment("table-real-push")
    header = ablation.ablation_table(push, "joint_velocity", [], manifest="m.json").columns
    assert "path" in [c.key for c in header] and "success" not in [c.key for c in header]


def test_study_ledger_counts_batches_once_and_only_current_rule_runs(tmp_path):
    """benchmarks/study_ledger.py: a batch of seeds shares one wall time (counted once per
    card), a pick run trained under an older task revision is listed but not in the study,
    and the page says how many runs are left."""
    import json

    ledger = _load("study_ledger")
    root = tmp_path / "records"

    def run(exp, space, seed, batch, revision, steps, card="NVIDIA H200", wall=900.0):
        d = root / exp / "train" / space / f"seed{seed}"
        d.mkdir(parents=True)
        kind = "PandaPickCuboid" if exp == "fig-pick-sim" else "PandaPushCuboid"
        m = {"status": "done", "experiment": exp, "action_space": space, "seed": seed, "seed_batch": batch,
             "segments": [{"card": card, "git_sha": "abcdef1234"}], "wall_time_s": wall, "env_steps": steps,
             "config": {"task": {"kind": kind}}, "final_evaluation": {"success_rate": 0.99, "return_mean": 12.5}}
        if revision is not None:
            m["task_revision"] = revision
        (d / "manifest.json").write_text(json.dumps(m))

    for s in (0, 1, 2, 3):
        run("fig-pick-sim", "joint_velocity", s, [0, 1, 2, 3], 1, 15_114_240)
    for s in (0, 1):  # a batch on an H100 with its metrics.csv: the projection's run
        run("fig-pick-sim", "joint_position_increment", s, [0, 1], 1, 15_114_240, card="NVIDIA H100 80GB HBM3", wall=600.0)
        (root / "fig-pick-sim" / "train" / "joint_position_increment" / f"seed{s}" / "metrics.csv").write_text(
            "step,wall_s,sps\n0,150.0,\n7557120,400.0,60000.0\n15114240,590.0,63000.0\n")
    run("fig-pick-sim", "ee_pose_increment", 0, None, None, 15_114_240)  # revision 0: not the study's
    # xdot seeds 0-2 batched; 1 and 2 cut during their final evaluations, which a process of
    # their own ran later on another card: the batch's time counts once, the later process's too
    run("fig-pick-sim", "ee_pose_velocity", 0, [0, 1, 2], 1, 15_114_240, wall=980.0)
    for s in (1, 2):
        run("fig-pick-sim", "ee_pose_velocity", s, [0, 1, 2], 1, 15_114_240, wall=1180.0)
        path = root / "fig-pick-sim" / "train" / "ee_pose_velocity" / f"seed{s}" / "manifest.json"
        m = json.loads(path.read_text())
        m["segments"] = [{"card": "NVIDIA H200", "git_sha": "abcdef1234", "from_env_step": 0, "seed_batch": [0, 1, 2], "from_wall_s": 0.0},
                         {"card": "NVIDIA H100 80GB HBM3", "git_sha": "abcdef1234", "from_env_step": 15_114_240,
                          "seed_batch": [1, 2], "from_wall_s": 975.0}]
        m["created"] = "2026-12-25T05:35:24+00:00"  # written when the run finished
        path.write_text(json.dumps(m))
    run("fig-push-sim", "joint_velocity", 0, None, None, 20_090_880, card="NVIDIA H100 80GB HBM3", wall=700.0)
    table = ledger.rows(root)
    assert len(table) == 11 and sum(r["in_study"] for r in table) == 10
    t = ledger.totals(table)
    assert t["device_s_per_card"] == {"NVIDIA H200": 900.0 + 980.0, "NVIDIA H100 80GB HBM3": 600.0 + 205.0 + 700.0}
    assert t["runs_done"] == 10 and t["runs_left"] == 70
    xdot1 = next(r for r in table if r["action_space"] == "ee_pose_velocity" and r["seed"] == 1)
    assert xdot1["cards"] == "NVIDIA H200 | NVIDIA H100 80GB HBM3" and xdot1["seed_batch"] == "0 1 2"
    v = next(r for r in table if r["action_space"] == "joint_velocity" and r["experiment"] == "fig-pick-sim")
    assert v["batch_env_steps_per_s"] == round(4 * 15_114_240 / 900.0)
    dq = next(r for r in table if r["action_space"] == "joint_position_increment")
    # where the wall time went: the step-0 row's wall_s, and 2 seeds x the last row's sps
    assert dq["startup_s"] == 150.0 and dq["batch_train_env_steps_per_s"] == 126_000
    push = next(r for r in table if r["experiment"] == "fig-push-sim")
    assert push["startup_s"] == "" and push["batch_train_env_steps_per_s"] == ""  # no metrics.csv
    page = ledger.study_page(table, t)
    assert "| fig-pick-sim | joint_velocity | 4 of 10 (0 1 2 3) | 0.990 to 0.990 |" in page and "70 left" in page
    # "Batches": each process once, its seeds' env steps in it summed, its wall the longest seed's
    procs = {p["key"]: p for p in ledger.processes(table)}
    assert len(procs) == 5  # v, dq, xdot 0-2, xdot 1-2 resumed, push v (dx revision 0 is not the study's)
    first, resumed = procs[("fig-pick-sim", "ee_pose_velocity", "0 1 2", 0)], procs[("fig-pick-sim", "ee_pose_velocity", "1 2", 15_114_240)]
    assert first["env_steps"] == 3 * 15_114_240 and first["seconds"] == 980.0 and first["card"] == "NVIDIA H200"
    assert resumed["env_steps"] == 0 and resumed["seconds"] == 205.0 and resumed["card"] == "NVIDIA H100 80GB HBM3"
    assert resumed["began"] == "2026-12-25T05:31:59+00:00"  # the finish less the last segment's 205 s
    assert first["began"] == ""  # an earlier segment without `started`: unknown
    assert "## Batches" in page and f"| 0 1 2 | NVIDIA H200 | abcdef1 | {3 * 15_114_240:,} | 980 |" in page
    total = 40 * (15_114_240 + 20_090_880)  # the H100 projection: the dq batch, the only batched H100 run
    rate = round(2 * 15_114_240 / 600.0)
    assert f"| as trained (wall time: start-up, training, evaluations) | {rate:,} | {total / rate / 3600:.1f} |" in page
    assert f"| {2 * 15_114_240 / 450.0:,.0f} | {total / (2 * 15_114_240 / 450.0) / 3600:.1f} |" in page  # 600 - 150 s
    assert f"| training alone (brax's `sps`: no start-up, no evaluations) | 126,000 | {total / 126_000 / 3600:.1f} |" in page


def test_study_next_batch_fills_the_spaces_evenly_pick_first():
    ledger = _load("study_ledger")

    def done(*runs):
        return [{"experiment": e, "action_space": a, "seed": s, "in_study": 1} for e, a, s in runs]

    assert ledger.next_batch([], 4) == ("fig-pick-sim", "joint_velocity", [0, 1, 2, 3])
    v4 = done(*[("fig-pick-sim", "joint_velocity", s) for s in range(4)])
    # v has 4 seeds: the next batch goes to the first space with fewer, not to v's seeds 4-7
    assert ledger.next_batch(v4, 4) == ("fig-pick-sim", "joint_position_increment", [0, 1, 2, 3])
    # a run outside the study (an older task revision) does not count as done
    old = [{**r, "in_study": 0} for r in done(("fig-pick-sim", "joint_position_increment", 0))]
    assert ledger.next_batch(v4 + old, 2) == ("fig-pick-sim", "joint_position_increment", [0, 1])
    pick = done(*[("fig-pick-sim", a, s) for a in ledger.SPACES for s in range(10)])
    push0 = done(*[("fig-push-sim", a, 0) for a in ledger.SPACES])
    assert ledger.next_batch(pick + push0, 5) == ("fig-push-sim", "joint_velocity", [1, 2, 3, 4, 5])
    assert ledger.next_batch(pick + done(*[("fig-push-sim", a, s) for a in ledger.SPACES for s in range(10)]), 4) is None
    cmd = ledger.batch_command("fig-push-sim", "joint_velocity", [1, 2])
    assert cmd.startswith('EXP=fig-push-sim SPACES=joint_velocity SEEDS="1 2" BATCH_SEEDS=2 STEPS=20000000 ')
    with pytest.raises(ValueError, match="--next"):
        ledger.next_batch([], 0)


def test_study_next_batch_leaves_the_runs_waiting_to_resume(tmp_path, capsys):
    """Unfinished runs parked in .resume/ are resumed first, and no new batch takes their seeds."""
    ledger = _load("study_ledger")
    base = tmp_path / "resume" / "fig-pick-sim" / "fig-pick-sim" / "train" / "ee_pose_velocity"
    for s in (1, 2, 3):
        (base / f"seed{s}" / "checkpoints").mkdir(parents=True)
    for s in (1, 2):
        (base / f"seed{s}" / "checkpoints" / "ckpt_0009_000015114240.npz").write_bytes(b"x")
    (base / "seed2" / "DONE").write_text("done")  # finished after all: nothing to resume
    assert ledger.pending_runs(tmp_path / "resume") == {("fig-pick-sim", "ee_pose_velocity"): [1]}
    assert ledger.pending_runs(tmp_path / "none") == {}
    done = [{"experiment": "fig-pick-sim", "action_space": a, "seed": s, "in_study": 1}
            for a in ledger.SPACES[:3] for s in range(5)] + [
            {"experiment": "fig-pick-sim", "action_space": "ee_pose_velocity", "seed": 0, "in_study": 1}]
    assert ledger.next_batch(done, 3, [("fig-pick-sim", "ee_pose_velocity", 1)]) == ("fig-pick-sim", "ee_pose_velocity", [2, 3, 4])
    records = tmp_path / "records"
    records.mkdir()
    ledger.main(["--records", str(records), "--out", str(tmp_path / "study.csv"), "--page", str(tmp_path / "study.md"),
                 "--next", "2", "--resume", str(tmp_path / "resume")])
    out = capsys.readouterr().out
    assert f'resume: RESUME={tmp_path / "resume"}/fig-pick-sim EXP=fig-pick-sim SPACES=ee_pose_velocity SEEDS="1" BATCH_SEEDS=1 ' in out
    assert 'next batch: EXP=fig-pick-sim SPACES=joint_velocity SEEDS="0 1" ' in out


def test_study_fit_keeps_as_many_seeds_as_the_cards_measured_batches_say_a_job_finishes(tmp_path, capsys):
    """--fit-s: the card's shortest start-up plus its slowest seconds per seed, scaled to the
    experiment's length; single-seed and resumed processes and other cards do not count."""
    ledger = _load("study_ledger")
    pick, push = ledger.STUDY["fig-pick-sim"], ledger.STUDY["fig-push-sim"]

    def proc(card, seeds, seconds, startup, from_step=0, exp="fig-pick-sim"):
        return {"key": (exp, "joint_velocity", seeds, from_step), "card": card, "env_steps": len(seeds.split()) * pick,
                "seconds": seconds, "startup_s": startup}

    procs = [proc("NVIDIA H100 80GB HBM3", "0 1 2 3", 1226.0, 26.0),   # 300 s per seed
             proc("NVIDIA H100 80GB HBM3", "4 5 6 7 8", 1400.0, 150.0),  # 250 s per seed, a colder start
             proc("NVIDIA H100 80GB HBM3", "9", 100.0, 20.0),            # one seed: not a batch
             proc("NVIDIA H100 80GB HBM3", "1 2", 60.0, 5.0, from_step=pick),  # resumed: no start-up to learn from
             proc("NVIDIA H200", "0 1 2 3 4", 1030.0, 30.0)]             # another card
    fit = ledger.fit_seeds(procs, "fig-pick-sim", 6, 1226.0, "H100")
    assert (fit["seeds"], fit["startup_s"], fit["per_seed_s"], fit["batches"]) == (4, 26.0, 300.0, 2)
    assert ledger.fit_seeds(procs, "fig-pick-sim", 6, 1225.0, "H100")["seeds"] == 3
    assert ledger.fit_seeds(procs, "fig-pick-sim", 2, 5000.0, "H100")["seeds"] == 2  # never more than asked for
    assert ledger.fit_seeds(procs, "fig-push-sim", 6, 1226.0, "H100")["per_seed_s"] == pytest.approx(300.0 * push / pick)
    none = ledger.fit_seeds(procs, "fig-pick-sim", 4, 300.0, "H100")
    assert none["seeds"] == 0 and none["projected_s"] == 326.0  # one seed's projection
    assert ledger.fit_seeds(procs, "fig-pick-sim", 4, 3000.0, "A100") is None
    records = tmp_path / "records"
    records.mkdir()
    args = ["--records", str(records), "--out", str(tmp_path / "study.csv"), "--page", str(tmp_path / "study.md"),
            "--resume", str(tmp_path / "none")]
    ledger.main(args + ["--next", "3", "--fit-s", "1200", "--card", "H100"])
    out = capsys.readouterr().out
    assert "fit: no batch of 2 or more seeds on a card named like 'H100'" in out
    assert 'next batch: EXP=fig-pick-sim SPACES=joint_velocity SEEDS="0 1 2" BATCH_SEEDS=3 STEPS=15000000 BUDGET_S=1200 ' in out
    for bad in (["--fit-s", "1200"], ["--next", "3", "--fit-s", "1200"], ["--next", "3", "--card", "H100"],
                ["--next", "3", "--fit-s", "0", "--card", "H100"]):
        with pytest.raises(SystemExit):
            ledger.main(args + bad)
    assert "--fit-s" in capsys.readouterr().err


def test_training_unchanged_compares_what_was_computed_not_how_long_it_took(tmp_path):
    probe = _load("training_unchanged", "benchmarks/probes")
    old, new = tmp_path / "old.csv", tmp_path / "new.csv"
    old.write_text("step,wall_s,sps,training/total_loss,eval/episode_reward\n0,12.5,,1.0,0.3\n40,40.1,2.0,0.9,0.4\n")
    new.write_text("step,wall_s,sps,training/total_loss,eval/episode_reward,eval/guided_episodes\n"
                   "0,11.0,,1.0,0.3,0\n40,38.0,2.2,0.9,0.4,0\n")
    same = probe.compare_metrics(old, new)
    assert same["differences"] == [] and same["common_columns"] == 3 and same["only_new"] == ["eval/guided_episodes"]
    new.write_text("step,wall_s,sps,training/total_loss,eval/episode_reward\n0,12.5,,1.0,0.3\n40,40.1,2.0,0.90000004,0.4\n")
    assert probe.compare_metrics(old, new)["differences"] == [
        {"row": 1, "column": "training/total_loss", "old": "0.9", "new": "0.90000004"}]


def test_twin_profile_parts_are_exclusive(monkeypatch):
    """A timed call inside another (a frame a policy call renders) counts for its own part only,
    so the parts of ``benchmarks/twin_profile.py``'s table add up to the wall time."""
    prof = _load("twin_profile")
    clock = [0.0]  # a clock that moves only when the loop below "works"
    monkeypatch.setattr(prof.time, "perf_counter", lambda: clock[0])

    class Loop:
        def render(self):
            clock[0] += 20.0

        def act(self):
            self.render()
            clock[0] += 10.0

    loop = Loop()
    timers = prof.PartTimers()
    timers.wrap(loop, "render", "render")
    timers.wrap(loop, "act", "policy")
    loop.act()
    loop.render()
    assert timers.calls == {"render": 2, "policy": 1}
    assert timers.seconds == {"render": 40.0, "policy": 10.0}  # not 30: the render inside act is render's


def _meta(pid, name, tid=None):
    e = {"ph": "M", "pid": pid, "name": "process_name" if tid is None else "thread_name", "args": {"name": name}}
    return e if tid is None else {**e, "tid": tid}


def _op(pid, tid, name, ts, dur, **args):
    return {"ph": "X", "pid": pid, "tid": tid, "name": name, "ts": ts, "dur": dur, **({"args": args} if args else {})}


def test_train_profile_summarizes_a_gpu_trace():
    """benchmarks/train_profile.py on a hand-written Chrome trace: the device's stream lines
    only (not a derived "XLA Ops" line), busy = the union of overlapping kernels per step,
    categories by kernel name then hlo_op (a dtype convert is no convolution, a Warp kernel
    named "convex" is a custom call, an unknown name is "other"), scopes from the compiled
    module's op_name (by hlo_op, or by the kernel's name for a fusion without one)."""
    prof = _load("train_profile")
    hlo = """
%fused_computation (param_0: f32[4]) -> f32[4] {
  %param_0 = f32[4]{0} parameter(0)
  %add.1 = f32[4]{0} add(%param_0, %param_0), metadata={op_name="jit(s)/rollout/while/body/env_step/add"}
  ROOT %mul.1 = f32[4]{0} multiply(%add.1, %add.1), metadata={op_name="jit(s)/rollout/while/body/env_step/mul"}
}

ENTRY %main (x: f32[4]) -> f32[4] {
  %x = f32[4]{0} parameter(0), metadata={op_name="x"}
  %cudnn-conv.1 = f32[4]{0} custom-call(%x), metadata={op_name="jit(s)/learn/while/body/update/transpose(jvp(policy))/conv"}
  %wat.3 = f32[4]{0} add(%x, %x), metadata={op_name="jit(s)/rollout/while/body/closed_call/policy/dot_general"}
  %custom-call.3 = f32[4]{0} custom-call(%x), metadata={op_name="jit(s)/rollout/while/body/env_step/ffi_call"}
  ROOT %loop_convert_fusion.2 = f32[4]{0} fusion(%x), kind=kLoop, calls=%fused_computation
}
"""
    names = prof.op_names(hlo)
    assert names["loop_convert_fusion.2"] == "jit(s)/rollout/while/body/env_step"  # what its computation shares
    step = prof.STEP
    events = [
        _meta(1, "/host:CPU"), _meta(1, "python", 10), _meta(2, "/device:GPU:0"),
        _meta(2, "Stream #7(Kernel)", 7), _meta(2, "Stream #8(Memcpy)", 8), _meta(2, "XLA Ops", 99),
        _op(1, 10, step, 0, 100, step_num="0"), _op(1, 10, step, 200, 100, step_num="1"),
        _op(1, 10, "PjitFunction(_training_step)", 1, 98),  # host work: no op
        _op(2, 7, "sm90_xmma_fprop_implicit_gemm_f32", 10, 30, hlo_op="cudnn-conv.1"),
        _op(2, 8, "MemcpyD2D", 20, 30),  # overlaps the conv: [10, 50] busy, not 60 µs
        _op(2, 7, "loop_convert_fusion_2", 60, 10),  # no hlo_op: found by its sanitized name
        _op(2, 99, "fusion.1", 0, 100, hlo_op="fusion.1"),  # derived line: left out
        _op(2, 7, "mystery_kernel", 210, 20, hlo_op="wat.3"),
        _op(2, 7, "_narrowphase_convex_box_cuda_kernel_forward", 240, 40, hlo_op="custom-call.3"),
    ]
    s = prof.summarize(events, names, top=3)
    assert s["ops_from"] == "device streams" and s["op_events"] == 5 and s["steps_found"] == 2
    assert s["wall_ms"] == [0.1, 0.1]
    assert s["busy_ms"] == pytest.approx([0.05, 0.06])  # [10,50] + [60,70]; [210,230] + [240,280]
    assert s["busy_share"] == pytest.approx(0.55)
    assert s["op_ms_per_step"] == pytest.approx(0.065)  # 130 µs over 2 steps
    cats = {c: v["ms"] for c, v in s["categories"].items()}
    assert cats == pytest.approx({"custom-call": 0.02, "convolution": 0.015, "copy/transpose/memset": 0.015,
                                  "other": 0.01, "fusion": 0.005})
    assert [o["op"] for o in s["top_ops"]] == ["_narrowphase_convex_box_cuda_kernel_forward",
                                               "sm90_xmma_fprop_implicit_gemm_f32", "MemcpyD2D"]
    assert s["top_ops"][0]["calls"] == 0.5 and s["top_ops"][0]["share"] == pytest.approx(40 / 130)
    scopes = {k: v["ms"] for k, v in s["scopes"].items()}
    assert scopes == pytest.approx({"rollout/env step": 0.025, "learn/update backward": 0.015,
                                    "unattributed (no op_name)": 0.015, "rollout/policy": 0.01})


def test_train_profile_cpu_trace_self_time_and_a_trace_without_ops():
    """A CPU trace has no device process: its host XLA ops (events with an hlo_op) count,
    a while-loop's body once (self time), and without a step annotation one window spans
    the ops. A trace with no op at all is summarized, not a crash."""
    prof = _load("train_profile")
    cpu = [_meta(1, "/host:CPU"), _meta(1, "tf_XLAPjRtCpuClient", 5),
           _op(1, 5, "while.5", 0, 100, hlo_op="while.5"), _op(1, 5, "ynn_fusion", 10, 30, hlo_op="ynn_fusion"),
           _op(1, 5, "end: ynn_fusion", 40, 1), _op(1, 5, "wrapped_tanh", 50, 20, hlo_op="wrapped_tanh")]
    s = prof.summarize(cpu, {}, top=5)
    assert s["ops_from"] == "host XLA ops" and s["op_events"] == 3 and s["steps_found"] == 0
    assert s["op_ms_per_step"] == pytest.approx(0.1) and s["busy_share"] == pytest.approx(1.0)
    assert {c: v["ms"] for c, v in s["categories"].items()} == pytest.approx({"control flow": 0.05, "fusion": 0.05})
    assert set(s["scopes"]) == {"unattributed (no op_name)"}
    empty = prof.summarize([_meta(1, "/host:CPU"), _op(1, 10, prof.STEP, 0, 50)], None)
    assert empty["ops_from"].startswith("none") and empty["categories"] == {} and empty["top_ops"] == []
    assert empty["wall_ms"] == [0.05] and empty["busy_share"] == 0.0


def test_train_profile_categories_and_scopes():
    prof = _load("train_profile")
    cases = {"sm90_xmma_wgrad_implicit_gemm": "convolution", "loop_convert_fusion": "fusion",
             "cutlass_80_tensorop_s1688gemm": "matmul", "nvjet_tst_128x64_64x6_1x1_v_bz_TNT": "matmul",
             "MemcpyD2H": "copy/transpose/memset",
             "_convex_narrowphase_cuda_kernel_forward": "custom-call", "ncclDevKernel_AllReduce": "collective",
             "while.5": "control flow", "input_reduce_fusion_3": "fusion", "mystery": "other"}
    assert {k: prof.classify(k) for k in cases} == cases
    assert prof.classify("mystery", "custom-call.3") == "custom-call"  # the hlo_op when the name says nothing
    assert prof.union_us([(0, 10), (5, 15), (20, 25), (21, 22)]) == 20
    base = "jit(_training_step)"
    scopes = {f"{base}/learn/while/body/update/jvp(policy)/dot_general": "learn/update forward",
              f"{base}/learn/while/body/update/transpose(jvp())/mul": "learn/update backward",
              f"{base}/learn/while/body/update/add": "learn/update optimizer",
              f"{base}/learn/while/body/random_permutation": "learn/other (normalizer, shuffle, pixel shift)",
              f"{base}/rollout/while/body/closed_call/policy/tanh": "rollout/policy",
              f"{base}/rollout/while/body/closed_call/env_step/ffi_call": "rollout/env step",
              f"{base}/rollout/while/body/stack": "rollout/other", f"{base}/split": "outside rollout and learn",
              None: "unattributed (no op_name)"}
    assert {k: prof.scope_of(k) for k in scopes} == scopes


def test_state_difference_of_two_env_states(env_throughput):
    """The graph-mode comparison: 0.0 for equal trees (NaN where both are NaN), the largest
    absolute difference otherwise, inf for a NaN on one side or a different structure."""
    def diff(x, y):
        return env_throughput.state_difference(x, y)[0]

    a = {"q": np.array([1.0, np.nan, 3.0]), "n": np.array([2, 4], np.int32), "flag": np.array([True])}
    same = {"q": np.array([1.0, np.nan, 3.0]), "n": np.array([2, 4], np.int32), "flag": np.array([True])}
    assert diff(a, same) == 0.0
    assert diff(a, {**same, "q": np.array([1.0, np.nan, 3.5])}) == 0.5
    assert diff(a, {**same, "n": np.array([2, 7], np.int32)}) == 3.0
    assert diff(a, {**same, "q": np.array([1.0, 2.0, 3.0])}) == float("inf")
    assert diff(a, {"q": a["q"]}) == float("inf")
    assert diff(a, {**same, "q": np.zeros(4)}) == float("inf")
