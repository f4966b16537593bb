"""Config validation: every malformed file fails with file, field, value and reason."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from actionbench.core.config import SCHEMA_VERSION, config_hash, load_config
from actionbench.core.errors import ConfigError
from actionbench.core.experiments import load_experiment, resolve_path
from actionbench.core.registry import get_registry

BASE = """
schema_version = 1
id = "t-exp"
kind = "training"
[task]
kind = "PandaPickCuboid"
[[action_spaces]]
kind = "joint_velocity"
scale = 1.0
"""


def write(tmp_path: Path, text: str, name: str = "c.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_base_is_valid(tmp_path):
    cfg = load_config(write(tmp_path, BASE))
    assert cfg.id == "t-exp" and cfg.action_spaces[0].scale == 1.0
    assert cfg.ppo.entropy_cost == 7.5e-3 and cfg.ppo.clipping_epsilon == 0.3


# (toml text appended/replacing, expected fragments of the message)
BAD = [
    ("wrong_type_scale", BASE.replace("scale = 1.0", 'scale = "fast"'), ["action_spaces.0.scale", "'fast'"]),
    ("negative_scale", BASE.replace("scale = 1.0", "scale = -1.0"), ["scale", "greater than 0", "-1.0"]),
    ("zero_scale", BASE.replace("scale = 1.0", "scale = 0"), ["scale", "greater than 0"]),
    ("unknown_top_key", BASE + "\nbogus = 1\n", ["bogus", "unknown key"]),
    ("unknown_task_key", BASE.replace('kind = "PandaPickCuboid"', 'kind = "PandaPickCuboid"\nlift = 3'), ["task.lift", "unknown key"]),
    ("unknown_action_space", BASE.replace('kind = "joint_velocity"', 'kind = "joint_velocty"'), ["action_spaces.0", "joint_velocty", "did you mean 'joint_velocity'"]),
    ("unknown_task", BASE.replace('kind = "PandaPickCuboid"', 'kind = "PandaPickCube"'), ["task", "PandaPickCube", "did you mean 'PandaPickCuboid'"]),
    ("unknown_kind", BASE.replace('kind = "training"', 'kind = "trainning"'), ["kind", "trainning"]),
    ("wrong_schema_version", BASE.replace("schema_version = 1", "schema_version = 99"), ["schema_version", "99", "newer"]),
    ("old_schema_version", BASE.replace("schema_version = 1", "schema_version = 0"), ["schema_version", "no migration"]),
    ("schema_version_string", BASE.replace("schema_version = 1", 'schema_version = "1"'), ["schema_version", "integer"]),
    ("bad_id", BASE.replace('id = "t-exp"', 'id = "Has Spaces"'), ["id", "Has Spaces"]),
    ("missing_id", BASE.replace('id = "t-exp"', ""), ["id", "Field required"]),
    ("missing_task", BASE.replace('[task]\nkind = "PandaPickCuboid"', ""), ["task", "Field required"]),
    ("no_action_spaces", BASE.split("[[action_spaces]]")[0].replace('kind = "training"', 'kind = "training"\naction_spaces = []'), ["action_spaces", "at least 1"]),
    ("duplicate_action_space", BASE + '\n[[action_spaces]]\nkind = "joint_velocity"\n', ["listed twice"]),
    ("kp_wrong_length", BASE + "\n[robot.position_actuator]\nkind = \"pd_position\"\nkp = [1.0, 2.0]\n", ["robot.position_actuator.kp", "7 values"]),
    ("kv_negative", BASE + "\n[robot.velocity_actuator]\nkind = \"p_velocity\"\nkv = [1,1,1,1,1,1,-1]\n", ["robot.velocity_actuator.kv", ">= 0"]),
    ("actuator_wrong_slot", BASE + "\n[robot.position_actuator]\nkind = \"p_velocity\"\n", ["robot.position_actuator", "p_velocity"]),
    ("gripper_band", BASE + "\n[robot.gripper]\nclose_threshold = 0.5\nopen_threshold = 0.1\n", ["robot.gripper", "open_threshold"]),
    ("gripper_threshold_range", BASE + "\n[robot.gripper]\nclose_threshold = -3\n", ["robot.gripper.close_threshold", "-3"]),
    ("ppo_lr_range", BASE + "\n[ppo]\nlearning_rate = 5\n", ["ppo.learning_rate", "less than 1"]),
    ("ppo_batch_divisibility", BASE + "\n[ppo]\nnum_envs = 1000\n", ["ppo", "multiple of num_envs"]),
    ("ppo_unknown", BASE + "\n[ppo]\nlr = 0.1\n", ["ppo.lr", "unknown key"]),
    ("seeds_type", BASE.replace('kind = "training"', 'kind = "training"\nseeds = "0-9"'), ["seeds", "'0-9'"]),
    ("ctrl_dt_not_multiple", BASE + "\n[robot]\nctrl_dt = 0.041\nsim_dt = 0.004\n", ["robot.ctrl_dt", "multiple"]),
    ("negative_sim_dt", BASE + "\n[robot]\nsim_dt = -0.001\n", ["robot.sim_dt", "greater than 0"]),
    ("image_size_small", BASE + "\n[robot]\nimage_size = 2\n", ["robot.image_size", "2"]),
    ("eval_scale_unknown_space", BASE + '\n[evaluation]\n[evaluation.backend]\nkind = "twin"\n[evaluation.action_scales]\nee_pose_increment = 0.02\n', ["evaluation.action_scales.ee_pose_increment", "not one of"]),
    ("eval_scale_nonpositive", BASE + '\n[evaluation]\n[evaluation.backend]\nkind = "twin"\n[evaluation.action_scales]\njoint_velocity = 0\n', ["evaluation.action_scales.joint_velocity", "> 0"]),
    ("eval_unknown_backend", BASE + '\n[evaluation]\n[evaluation.backend]\nkind = "rael"\n', ["evaluation.backend", "rael", "did you mean 'real'"]),
    ("eval_trials_zero", BASE + '\n[evaluation]\ntrials = 0\n[evaluation.backend]\nkind = "twin"\n', ["evaluation.trials", "greater than 0"]),
    ("dx_workspace_order", BASE.replace('kind = "joint_velocity"\nscale = 1.0', 'kind = "ee_pose_increment"\nworkspace_x = [0.8, 0.2]'), ["action_spaces.0.workspace_x", "must be below"]),
    ("dq_base_enum", BASE.replace('kind = "joint_velocity"\nscale = 1.0', 'kind = "joint_position_increment"\nbase = "ctrl"'), ["base", "'ctrl'"]),
    ("task_episode_negative", BASE.replace('kind = "PandaPickCuboid"', 'kind = "PandaPickCuboid"\nepisode_seconds = -6'), ["episode_seconds", "greater than 0"]),
    ("guided_prob_range", BASE.replace('kind = "PandaPickCuboid"', 'kind = "PandaPickCuboid"\nguided_reset_prob = 1.5'), ["guided_reset_prob", "1.5"]),
    ("randomizer_unknown", BASE + '\n[[randomizers]]\nkind = "no_such_randomizer"\n', ["randomizers.0", "no_such_randomizer"]),
]


@pytest.mark.parametrize("name,text,fragments", BAD, ids=[b[0] for b in BAD])
def test_malformed_config(tmp_path, name, text, fragments):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    msg = str(exc.value)
    assert str(path) in msg
    for frag in fragments:
        assert frag in msg, f"{frag!r} not in {msg!r}"


def test_invalid_toml(tmp_path):
    path = write(tmp_path, "id = \n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(path)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "nope.toml")


def test_directory_not_file(tmp_path):
    with pytest.raises(ConfigError, match="is a directory"):
        load_config(tmp_path)


def test_binary_file(tmp_path):
    p = tmp_path / "x.toml"
    p.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ConfigError, match="not a text file"):
        load_config(p)


def test_unknown_experiment_id_suggests():
    with pytest.raises(ConfigError, match="did you mean 'table-real-pick'"):
        resolve_path("table-real-pik")


def test_override_unknown_key_lists_valid(tmp_path):
    with pytest.raises(ConfigError) as exc:
        load_config(write(tmp_path, BASE), ["ppo.learnin_rate=3e-4"])
    assert "did you mean 'learning_rate'" in str(exc.value) and "entropy_cost" in str(exc.value)


def test_override_bad_value(tmp_path):
    with pytest.raises(ConfigError, match="ppo.learning_rate"):
        load_config(write(tmp_path, BASE), ["ppo.learning_rate=-1"])


def test_override_no_equals(tmp_path):
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        load_config(write(tmp_path, BASE), ["ppo.learning_rate"])


def test_override_of_a_plugin_union_checks_the_chosen_plugins_fields():
    """evaluation.backend is a union (twin | sim | real): a key below it is checked against
    the backend the config chose, not the union's first member (until 2026-12-14 every
    twin setting was refused with the real backend's keys listed)."""
    from actionbench.core.experiments import load_experiment

    _, path = load_experiment("table-real-push")  # backend: twin
    cfg = load_config(path, ["evaluation.backend.camera_latency_s=0.0"])
    assert cfg.evaluation.backend.kind == "twin" and cfg.evaluation.backend.camera_latency_s == 0.0
    with pytest.raises(ConfigError) as exc:
        load_config(path, ["evaluation.backend.robot_ip=10.0.0.2"])
    assert "unknown key 'robot_ip'" in str(exc.value) and "command_latency_s" in str(exc.value)
    # an override that switches the plugin first: the keys after it are the new plugin's
    cfg = load_config(path, ["evaluation.backend.kind=sim", "evaluation.backend.num_worlds=4"])
    assert cfg.evaluation.backend.kind == "sim" and cfg.evaluation.backend.num_worlds == 4


def test_override_applies(tmp_path):
    cfg = load_config(write(tmp_path, BASE), ["ppo.learning_rate=3e-4", "seeds=[3]"])
    assert cfg.ppo.learning_rate == 3e-4 and cfg.seeds == [3]


def test_configs_are_frozen(tmp_path):
    cfg = load_config(write(tmp_path, BASE))
    with pytest.raises(Exception):
        cfg.ppo.learning_rate = 1.0


def test_hash_stable_and_sensitive(tmp_path):
    a = load_config(write(tmp_path, BASE, "a.toml"))
    b = load_config(write(tmp_path, "# a comment\n" + BASE, "b.toml"))
    c = load_config(write(tmp_path, BASE.replace("scale = 1.0", "scale = 0.5"), "c.toml"))
    assert config_hash(a) == config_hash(b) != config_hash(c)
    assert len(config_hash(a)) == 12


@pytest.mark.parametrize("exp_id", get_registry().names("experiment"))
def test_shipped_experiments_validate(exp_id):
    cfg, path = load_experiment(exp_id)
    assert cfg.id == exp_id and cfg.schema_version == SCHEMA_VERSION and path.exists()


def test_paper_scales():
    pick, _ = load_experiment("table-real-pick")
    push, _ = load_experiment("table-real-push")
    alt, _ = load_experiment("table-real-push-dq003")
    sim = {a.kind: a.scale for a in pick.action_spaces}
    assert sim == {"ee_pose_increment": 0.05, "ee_pose_velocity": 0.05, "joint_position_increment": 0.05, "joint_velocity": 1.0}
    assert pick.evaluation.action_scales == {"ee_pose_increment": 0.02, "ee_pose_velocity": 0.01, "joint_position_increment": 0.06, "joint_velocity": 0.20}
    assert push.evaluation.action_scales == {"ee_pose_increment": 0.02, "ee_pose_velocity": 0.01, "joint_position_increment": 0.05, "joint_velocity": 0.15}
    assert alt.evaluation.action_scales["joint_position_increment"] == 0.03
    assert pick.evaluation.ee_x_min == {"ee_pose_increment": 0.45}


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "actionbench.core.cli", *args], capture_output=True, text=True, timeout=120)


def test_cli_validate_bad_file_exit_code(tmp_path):
    path = write(tmp_path, BASE.replace("scale = 1.0", 'scale = "x"'))
    r = run_cli("validate", str(path))
    assert r.returncode == 2 and "Traceback" not in r.stderr and str(path) in r.stderr


def test_cli_config_show_resolves():
    r = run_cli("config", "show", "table-real-pick")
    assert r.returncode == 0 and "config hash" in r.stdout and 'id = "table-real-pick"' in r.stdout


def test_config_show_explain_lists_descriptions():
    r = run_cli("config", "show", "fig-pick-sim", "--format", "explain")
    assert r.returncode == 0
    assert "ppo.num_envs = 1024    # Parallel training environments." in r.stdout
    assert "action_spaces.3.scale = 1.0    # rad/s per unit action" in r.stdout


# -- inheritance (extends), --set on array items, "did you mean" for keys in files --------

#: config hashes of the shipped experiments: results and runs are recorded under them, so no
#: change of the config code may move them (docs/reports/*/manifest.json carry three of them)
SHIPPED_HASHES = {
    "fig-collision-jerk": "e6e43c0c0ade", "fig-pick-sim": "b79135655fbe", "fig-push-sim": "3b38da72fb59",
    "tab-action-scaling": "52c2cd41743a", "table-real-pick": "f6907d3dc399", "table-real-push-dq003": "51870bf8507b",
    "table-real-push": "17f402f85d31",
}


@pytest.mark.parametrize("exp_id", sorted(SHIPPED_HASHES))
def test_shipped_experiment_hashes_unchanged(exp_id):
    cfg, _ = load_experiment(exp_id)
    assert cfg.extends is None and cfg.extends_hash is None
    assert config_hash(cfg) == SHIPPED_HASHES[exp_id]


def test_shipped_hashes_match_committed_reports():
    import json

    root = Path(__file__).resolve().parents[1] / "docs" / "reports"
    for m in sorted(root.glob("*/manifest.json")):
        data = json.loads(m.read_text())
        cfg, _ = load_experiment(data["experiment"])
        assert config_hash(cfg) == data["config_hash"], m


EXTENDS = """
extends = "table-real-pick"
id = "mine-real-pick"
[[add_action_spaces]]
kind = "ee_position_increment"
scale = 0.02
[evaluation.action_scales]
ee_position_increment = 0.01
"""


def test_extends_merges_and_records_the_base(tmp_path):
    base, _ = load_experiment("table-real-pick")
    cfg = load_config(write(tmp_path, EXTENDS))
    assert [a.kind for a in cfg.action_spaces] == [a.kind for a in base.action_spaces] + ["ee_position_increment"]
    assert cfg.evaluation.action_scales == {**base.evaluation.action_scales, "ee_position_increment": 0.01}
    assert cfg.evaluation.trials == base.evaluation.trials and cfg.training == "fig-pick-sim"
    assert cfg.reported == base.reported and cfg.robot == base.robot
    assert cfg.extends == "table-real-pick" and cfg.extends_hash == config_hash(base)
    # a file spelling out the same resolved config has the same hash (extends* are provenance only)
    from actionbench.core.config import to_toml

    full = to_toml(cfg).replace('extends = "table-real-pick"\n', "")
    full = "\n".join(line for line in full.splitlines() if not line.startswith("extends_hash"))
    assert config_hash(load_config(write(tmp_path, full, "full.toml"))) == config_hash(cfg)
    # `config show` output loads back to the same config (idempotent)
    assert load_config(write(tmp_path, to_toml(cfg), "shown.toml")) == cfg


def test_extends_rules(tmp_path):
    # arrays replace; the base's per-space scales of spaces no longer listed are dropped
    cfg = load_config(write(tmp_path, 'extends = "table-real-pick"\nid = "only-v"\nseeds = [0]\n'
                            '[[action_spaces]]\nkind = "joint_velocity"\nscale = 1.0\n'))
    assert [a.kind for a in cfg.action_spaces] == ["joint_velocity"] and cfg.seeds == [0]
    assert cfg.evaluation.action_scales == {"joint_velocity": 0.2} and cfg.evaluation.ee_x_min == {}
    # a plugin table of another kind replaces the base's
    cfg = load_config(write(tmp_path, 'extends = "table-real-pick"\nid = "on-sim"\n[evaluation.backend]\nkind = "sim"\n'))
    assert cfg.evaluation.backend.kind == "sim"
    # a path base, relative to the extending file; chains resolve
    write(tmp_path, EXTENDS, "mid.toml")
    cfg = load_config(write(tmp_path, 'extends = "mid.toml"\nid = "leaf"\n[evaluation]\ntrials = 3\n', "leaf.toml"))
    assert cfg.evaluation.trials == 3 and cfg.action_spaces[-1].kind == "ee_position_increment"
    cases = [
        ('extends = "table-real-pik"\nid = "x"\n', "did you mean 'table-real-pick'"),
        ('extends = "table-real-pick"\n', "needs an id of its own"),
        ('extends = "table-real-pick"\nid = "table-real-pick"\n', "id of the experiment it extends"),
        ('extends = "table-real-pick"\nid = "x"\nextends_hash = "000000000000"\n', "the base changed"),
        ('extends = "table-real-pick"\nid = "x"\n[[add_action_spaces]]\nkind = "joint_velocity"\nscale = 1.0\n', "listed twice"),
        ('id = "x"\nkind = "training"\n[task]\nkind = "PandaPickCuboid"\n[[add_action_spaces]]\nkind = "joint_velocity"\nscale = 1.0\n',
         "only allowed in a file that extends"),
        ('extends = "table-real-pick"\nid = "x"\n[evaluation]\ntrails = 3\n', "did you mean 'trials'"),
        ('extends = "cycle.toml"\nid = "x"\n', "a cycle"),
    ]
    for i, (text, fragment) in enumerate(cases):
        name = "cycle.toml" if "cycle" in text else f"bad{i}.toml"
        p = write(tmp_path, text, name)
        with pytest.raises(ConfigError) as exc:
            load_config(p)
        assert fragment in str(exc.value) and str(p) in str(exc.value), (text, str(exc.value))


def test_unknown_key_in_a_file_suggests(tmp_path):
    p = write(tmp_path, BASE.replace("scale = 1.0", "scal = 1.0") + "[ppo]\nlearnin_rate = 1e-4\n")
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    msg = str(exc.value)
    assert "action_spaces.0.scal: unknown key 'scal'; did you mean 'scale'?" in msg
    assert "ppo.learnin_rate: unknown key 'learnin_rate'; did you mean 'learning_rate'?" in msg


def test_override_addresses_action_spaces_by_name_or_index(tmp_path):
    path = write(tmp_path, EXTENDS)
    cfg = load_config(path, ["action_spaces.ee_position_increment.scale=0.3", "action_spaces.0.scale=0.07"])
    assert cfg.action_spaces[-1].scale == 0.3 and cfg.action_spaces[0].scale == 0.07
    for override, fragment in [
        ("action_spaces.ee_position_incremnt.scale=0.3", "did you mean 'ee_position_increment'"),
        ("action_spaces.9.scale=1", "no index 9"),
        ("action_spaces.4.scal=1", "did you mean 'scale'"),
        ("randomizers.0.alpha=1", "has no items to address"),
    ]:
        with pytest.raises(ConfigError, match=fragment):
            load_config(path, [override])
    # switching a plugin's kind drops the old plugin's (inherited) fields
    assert load_config(path, ["evaluation.backend.kind=sim"]).evaluation.backend.kind == "sim"


def test_extra_action_space_gets_its_params_defaults():
    from actionbench.core.config import load_config as lc

    _, path = load_experiment("fig-pick-sim")
    cfg = lc(path, ["action_spaces.ee_position_increment.scale=0.03"], extra_action_spaces=["ee_position_increment"])
    assert cfg.action_spaces[-1].kind == "ee_position_increment" and cfg.action_spaces[-1].scale == 0.03
    assert lc(path, extra_action_spaces=["ee_position_increment"]).action_spaces[-1].workspace_z == (0.02, 0.5)
    with pytest.raises(ConfigError, match="did you mean 'joint_velocity'"):
        lc(path, extra_action_spaces=["joint_velocty"])


def test_cli_validate_takes_ids():
    r = run_cli("validate", "table-real-pick")
    assert r.returncode == 0 and "valid (id table-real-pick, hash f6907d3dc399)" in r.stdout


@pytest.mark.parametrize("exp", ["fig-pick-sim", "fig-push-sim", "table-real-pick", "table-real-push"])
def test_a_resolved_configs_dump_validates_again_with_the_same_hash(exp):
    """What a manifest or a sweep worker holds (``model_dump(mode="json")``, with
    ``extends = None``) validates under the strict rules as the same config."""
    from actionbench.core.config import config_hash, validate_dict
    from actionbench.core.experiments import load_experiment

    cfg, _ = load_experiment(exp)
    again = validate_dict(cfg.model_dump(mode="json"), f"{exp} (dump)")
    assert config_hash(again) == config_hash(cfg)
