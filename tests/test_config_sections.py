"""The configuration's sections, its generated reference, and the grouped and flat file forms."""

import dataclasses
import hashlib
import json
import re
from pathlib import Path

import pytest
import yaml

from multiscope.cli import main
from multiscope.errors import ConfigError
from multiscope.estimator.config import (SECTIONS, EstimatorConfig, Losses, config_from_dict, fields_by_section,
                                         load_config, section_of)
from multiscope.estimator.config_reference import commented_yaml, markdown, range_of, reference

ROOT = Path(__file__).resolve().parent.parent
FIELDS = [f.name for f in dataclasses.fields(EstimatorConfig)]

# What each shipped benchmark configuration held, flat, before the files were grouped.
SHIPPED = {
    "cloud_memory.yaml": {"memory_mode": "cloud"},
    "friction_prior.yaml": {"friction_angle_sigma_deg": 6.0},
    "line_shortlist_96.yaml": {"joint_search_line_shortlist": 96},
    "mu_0.4.yaml": {"mu": 0.4},
    "no_joint_search.yaml": {"joint_search": False},
    "no_prior_starts.yaml": {"refine_prior_starts": 0},
    "no_refine.yaml": {"refine": False},
    "online_fast.yaml": {"scope_steps": 10, "refine_modes": 2, "refine_restarts": 0, "refine_prior_starts": 1,
                         "refine_max_evaluations": 100, "joint_search": False},
    "paper_delta_c_20.yaml": {"n_opp_search": 60, "delta_c": 20.0, "memory_mode": "cloud", "refine": False,
                              "joint_search": False},
    "particles_120.yaml": {"n_opp": 120, "n_opp_search": 320, "n_pairs_scored": 512},
    "search_lite.yaml": {"joint_search_candidates": 200, "joint_search_iterations": 10},
    "smooth_cone.yaml": {"refine_cone": "smooth"},
    "tempered.yaml": {"resample_temperature": 10.0},
    "tempered_smooth_cone.yaml": {"resample_temperature": 10.0, "refine_cone": "smooth"},
}


def _error(tmp_path, text, name="my.yaml"):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert "\n" not in message, message
    return message.replace(str(path), name)


def test_every_field_has_a_section_a_unit_and_a_meaning():
    assert list(SECTIONS) == ["filter", "scoring", "refinement", "search", "models", "ablations"]
    for f in dataclasses.fields(EstimatorConfig):
        assert f.metadata.get("section") in SECTIONS, f.name
        assert isinstance(f.metadata.get("unit"), str) and f.metadata["unit"].strip(), f.name
        meaning = f.metadata.get("meaning")
        assert isinstance(meaning, str) and len(meaning) > 10 and meaning.endswith("."), f.name
        assert "\n" not in meaning and not re.search(r"\. [A-Z]", meaning), (f.name, "one sentence")
    grouped = fields_by_section()
    assert {s: len(names) for s, names in grouped.items()} == {
        "filter": 19, "scoring": 10, "refinement": 19, "search": 17, "models": 11, "ablations": 7}
    assert sorted(n for names in grouped.values() for n in names) == sorted(FIELDS)
    # No section is named like a field, so a top-level key is one or the other.
    assert not set(SECTIONS) & set(FIELDS)
    assert section_of("losses") == "scoring" and section_of("joint_search") == "search"
    assert section_of("memory_mode") == "ablations" and section_of("n_opp") == "filter"


def test_to_dict_is_unchanged_by_the_sections():
    # The digest of the defaults' record at the commit before the sections: the reproduce runner keys
    # resumable records on it, so the sections must not change a key, a value or the order.
    # The keys the fit test and the misses' evidence added since (filter_belief, consistency_alpha, free_space*)
    # change the digest, as they change what a trial gives, and so does a default changed since
    # (joint_search_line_shortlist 96 -> 400); without them it is the old one.
    record = EstimatorConfig().to_dict()
    assert list(record) == FIELDS and record["n_opp"] == 60 and record["losses"]["memory"] is True
    added = {"filter_belief": "refined", "consistency_alpha": 0.01, "free_space": True, "free_space_tolerance": 0.0005,
             "free_space_sigma": 0.0005, "free_space_step": 0.002}
    assert {k: record.pop(k) for k in added} == added
    assert record["joint_search_line_shortlist"] == 400
    record["joint_search_line_shortlist"] = 96
    assert hashlib.sha1(json.dumps(record).encode()).hexdigest() == "88cb55905e24ac9ae9251f91928f935238556f4a"


def test_ranges_are_read_from_the_annotations():
    assert range_of("n_opp") == "integer in [2, 4000]"
    assert range_of("seed") == "integer in [0, 2^63 - 1]"
    assert range_of("n_pairs_scored") == "integer >= 1"
    assert range_of("clp_motion_radius") == "number in (0, 0.1]"
    assert range_of("elite_fraction") == "number in [0, 1)"
    assert range_of("scale_force") == "number in [1e-9, 1e6]"
    assert range_of("sigma_force") == "number in [1e-6, 500]"
    assert range_of("friction_angle_sigma_deg") == "null or number in (0, 90]"
    assert range_of("memory_mode") == "cloud, lines or both"
    assert range_of("estimate") == "weighted_mean or best"
    assert range_of("noise_initial") == "three numbers, each in (0, 1]"
    assert range_of("refine") == "true or false"
    assert range_of("losses").startswith("letters of PCFWM")


def test_the_integer_ranges_stated_are_the_ones_checked():
    # Independent of how the range text is made: a value one past each stated bound is refused.
    checked = 0
    for name in FIELDS:
        match = re.fullmatch(r"integer (?:in \[(\d+), (\d+)\]|>= (\d+))", range_of(name))
        if not match:
            continue
        low = int(match.group(1) or match.group(3))
        with pytest.raises(ConfigError, match=rf"^f\.yaml: {name} = {low - 1}: expected >= {low}$"):
            config_from_dict({name: low - 1}, where="f.yaml")
        if match.group(2):
            high = int(match.group(2))
            with pytest.raises(ConfigError, match=rf"^f\.yaml: {name} = {high + 1}: expected <= {high}$"):
                config_from_dict({name: high + 1}, where="f.yaml")
        checked += 1
    assert checked == 26  # every integer field but seed (bounded by 2^63 - 1)


def test_grouped_flat_and_mixed_files_load_the_same(tmp_path):
    grouped = tmp_path / "grouped.yaml"
    grouped.write_text("filter:\n  n_opp: 40\n  noise_final: [0.0003, 0.0003, 0.004]\n"
                       "scoring:\n  losses: P+C+F\n  scale_force: 0.25\n"
                       "search: {joint_search: false}\nablations:\n  memory_mode: both\nmodels:\n")
    flat = tmp_path / "flat.yaml"
    flat.write_text("n_opp: 40\nnoise_final: [0.0003, 0.0003, 0.004]\nlosses: P+C+F\nscale_force: 0.25\n"
                    "joint_search: false\nmemory_mode: both\n")
    mixed = tmp_path / "mixed.json"
    mixed.write_text(json.dumps({"n_opp": 40, "noise_final": [0.0003, 0.0003, 0.004],
                                 "scoring": {"losses": {"penetration": True, "contact": True, "force": True,
                                                        "wrench": False, "memory": False}, "scale_force": 0.25},
                                 "joint_search": False, "ablations": {"memory_mode": "both"}}))
    config = load_config(grouped)
    assert config.n_opp == 40 and config.noise_final == (0.0003, 0.0003, 0.004)
    assert config.losses == Losses(True, True, True, False, False) and config.scale_force == 0.25
    assert config.joint_search is False and config.memory_mode == "both" and config.mu == 0.5
    assert load_config(flat) == config and load_config(mixed) == config


def test_a_key_given_twice_is_an_error_naming_both(tmp_path):
    assert _error(tmp_path, "n_opp: 40\nfilter:\n  n_opp: 50\n") == \
        "my.yaml: n_opp is given twice, as n_opp and as filter.n_opp: keep one"
    assert _error(tmp_path, "scoring:\n  losses: full\nlosses: P\n") == \
        "my.yaml: losses is given twice, as scoring.losses and as losses: keep one"


def test_unknown_sections_and_keys_are_one_line_with_a_hint(tmp_path):
    assert _error(tmp_path, "filtre:\n  n_opp: 40\n") == \
        "my.yaml: unknown section filtre (did you mean filter? `multiscope config` lists them all)"
    assert _error(tmp_path, "filter:\n  n_op: 40\n") == \
        "my.yaml: unknown option filter.n_op (did you mean filter.n_opp? `multiscope config` lists them all)"
    assert _error(tmp_path, "refinement:\n  joint_search_mode: 3\n") == \
        "my.yaml: unknown option refinement.joint_search_mode (did you mean search.joint_search_modes? " \
        "`multiscope config` lists them all)"
    assert _error(tmp_path, "refine_restart: 3\n") == \
        "my.yaml: unknown option refine_restart (did you mean refine_restarts? `multiscope config` lists them all)"
    assert _error(tmp_path, "zzz: 1\n") == "my.yaml: unknown option zzz (`multiscope config` lists them all)"
    assert _error(tmp_path, "filter:\n  mu: 0.4\n") == \
        "my.yaml: filter.mu: mu belongs in section models (write models.mu)"
    assert _error(tmp_path, "filter: 60\n") == \
        "my.yaml: filter = 60: expected a mapping of the filter section's options"


def test_a_bad_value_in_a_section_is_named_as_the_file_wrote_it(tmp_path):
    assert _error(tmp_path, "filter:\n  n_opp: 1\n") == "my.yaml: filter.n_opp = 1: expected >= 2"
    assert _error(tmp_path, "scoring:\n  losses: {memory: 'no'}\n") == \
        "my.yaml: scoring.losses.memory = 'no': expected true or false"
    assert _error(tmp_path, "scoring:\n  losses: X\n") == \
        "my.yaml: scoring.losses 'X': expected letters from P, C, F, W, M (or 'full')"
    assert _error(tmp_path, "refinement:\n  mode_separation: [0.003, 0.003]\n") == \
        "my.yaml: refinement.mode_separation = [0.003, 0.003]: expected three numbers [x, z, theta]"
    assert _error(tmp_path, "n_opp: 1\n") == "my.yaml: n_opp = 1: expected >= 2"  # the flat form as before


def test_the_shipped_benchmark_configs_are_grouped_and_load_as_before():
    paths = sorted((ROOT / "benchmarks" / "configs").glob("*.yaml"))
    assert [p.name for p in paths] == sorted(SHIPPED)
    for path in paths:
        data = yaml.safe_load(path.read_text())
        assert set(data) <= set(SECTIONS), (path.name, sorted(data))
        loaded = load_config(path)
        assert loaded == config_from_dict(SHIPPED[path.name]), path.name
        assert loaded.to_dict() == {**EstimatorConfig().to_dict(), **SHIPPED[path.name]}, path.name


def test_config_command_writes_the_grouped_yaml_with_every_key_commented(tmp_path, capsys):
    out = tmp_path / "c.yaml"
    assert main(["config", "--out", str(out)]) == 0
    text = out.read_text()
    assert capsys.readouterr().out == f"wrote {out}\n"
    assert load_config(out) == EstimatorConfig()
    assert [k for k in yaml.safe_load(text)] == list(SECTIONS)
    assert "docs/configuration.md" in text and "docs/estimator.md" not in text
    lines = text.splitlines()
    for key in reference():
        (i,) = [j for j, line in enumerate(lines) if line.startswith(f"  {key.name}: ")]
        comment = " ".join(line.strip("# ") for line in lines[i - 4:i] if line.lstrip().startswith("#"))
        assert key.range in comment and key.meaning.split()[-1] in comment, (key.name, comment)
        assert ("no unit" if key.unit == "—" else f"unit {key.unit}") in comment, (key.name, comment)
        assert "default" not in lines[i - 1], key.name  # every key at its default says none
    assert "  n_opp: 60" in lines and "  losses: full" in lines and "  friction_angle_sigma_deg: null" in lines


def test_config_command_says_the_default_where_a_file_differs_and_reads_back_to_the_bit(tmp_path, capsys):
    source = tmp_path / "mine.yaml"
    source.write_text("n_opp: 12\nlosses: P+C\nnoise_initial: [0.1, 0.03333333333333333, 0.7]\n"
                      "ablations:\n  friction_angle_sigma_deg: 6.5\n")
    assert main(["config", "--config", str(source)]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    i = lines.index("  n_opp: 12")
    assert lines[i - 1] == "  #   no unit; integer in [2, 4000]; default 60"
    assert lines[lines.index("  losses: P+C") - 1].endswith("; default full")
    assert lines[lines.index("  friction_angle_sigma_deg: 6.5") - 1].endswith("; default null")
    assert lines[lines.index("  mu: 0.5") - 1] == "  #   no unit; number in [0.01, 10]"
    printed = tmp_path / "printed.yaml"
    printed.write_text(text)
    assert load_config(printed) == load_config(source)
    assert load_config(printed).noise_initial == (0.1, 0.03333333333333333, 0.7)


def test_the_reference_doc_is_what_the_generator_writes_now():
    committed = (ROOT / "docs" / "configuration.md").read_text(encoding="utf-8")
    assert committed == markdown(), "docs/configuration.md is out of date: run python tools/config_reference.py"
    for key in reference():
        row = f"| `{key.name}` | `{key.default}` | {key.unit} | {key.range} | {key.meaning} |"
        assert row in committed, key.name
    assert "| `n_opp` | `60` | — | integer in [2, 4000] | Object-pose particles per object (the paper's n_pp). |" \
        in committed
    for section in SECTIONS:
        assert f"\n## {section}\n" in committed
    assert "(configuration.md)" in (ROOT / "docs" / "estimator.md").read_text(encoding="utf-8")
