from __future__ import annotations

import pytest

from adaptive_lio_sam.config import (
    ConfigError,
    Params,
    flatten_params,
    load_params,
    parse_override,
    read_param_yaml,
    write_params_yaml,
)


def test_package_params_yaml_is_lio_sam_park_defaults(repo_root):
    p = load_params([repo_root / "config" / "params.yaml"])
    assert (p.pointCloudTopic, p.imuTopic, p.gpsTopic) == ("points_raw", "imu_raw", "gps/fix")
    assert p.N_SCAN == 16 and p.Horizon_SCAN == 1800
    assert p.extrinsicRot == [-1, 0, 0, 0, 1, 0, 0, 0, -1]
    assert p.extrinsicRPY == [0, -1, 0, 1, 0, 0, 0, 0, 1]
    assert p.mappingProcessInterval == pytest.approx(0.15)
    # every key of the YAML is a known parameter (load_params is strict)
    assert set(read_param_yaml(repo_root / "config" / "params.yaml")) <= set(flatten_params(p))


@pytest.mark.parametrize("policy", ["static", "threshold", "adaptive", "budget"])
def test_policy_files_layer_on_params(repo_root, policy):
    p = load_params([repo_root / "config" / "params.yaml",
                     repo_root / "config" / "policies" / f"{policy}.yaml"])
    assert p.interval_policy.type == policy


def test_overrides_win_and_are_typed():
    p = load_params([], ["N_SCAN:=32", "interval_policy.adaptive.alpha:=0.8", "savePCD:=false"])
    assert p.N_SCAN == 32 and isinstance(p.N_SCAN, int)
    assert p.interval_policy.adaptive.alpha == 0.8
    assert p.savePCD is False


def test_integer_yaml_values_become_floats(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    lidarMinRange: 2\n    extrinsicTrans: [0, 0, 1]\n")
    p = load_params([f])
    assert isinstance(p.lidarMinRange, float) and p.extrinsicTrans == [0.0, 0.0, 1.0]


def test_ros1_lio_sam_layout_is_read(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("lio_sam:\n  N_SCAN: 64\n  Horizon_SCAN: 1024\n  sensor: ouster\n")
    p = load_params([f])
    assert (p.N_SCAN, p.Horizon_SCAN, p.sensor) == (64, 1024, "ouster")


@pytest.mark.parametrize("override, match", [
    ("interval_policy.type:=fastest", r"interval_policy\.type.*unknown policy"),
    ("interval_policy.adaptive.w_p:=0.7", r"w_p \+ w_o.*sum to 1"),
    ("interval_policy.threshold.short_interval:=3.0", r"short_interval.*inverted"),
    ("interval_policy.adaptive.min_interval:=-0.1", r"min_interval.*> 0"),
    ("mappingProcessInterval:=0", r"mappingProcessInterval.*positive"),
    ("extrinsicRot:=[1, 0, 0, 0, 1, 0, 0, 0]", r"extrinsicRot has 8 values"),
    ("extrinsicRot:=[1, 1, 0, 0, 1, 0, 0, 0, 1]", r"extrinsicRot is not a rotation"),
    ("N_SCAN:=abc", r"N_SCAN = 'abc': expected int"),
    ("lidarMinRange:=5000", r"lidarMinRange.*lidarMaxRange"),
    ("surroundingKeyframeRecentSeconds:=-1", r"surroundingKeyframeRecentSeconds.*>= 0"),
    ("surroundingKeyframeMaxCount:=-1", r"surroundingKeyframeMaxCount = -1: must be >= 0"),
    ("surroundingKeyframeMaxCount:=2.5", r"surroundingKeyframeMaxCount = 2.5: expected int"),
    ("loopClosureMinSpacing:=-2", r"loopClosureMinSpacing = -2.0: must be a number >= 0"),
    ("imu_preintegration.correction_translation_sigma:=0", r"correction_translation_sigma.*> 0"),
    ("imu_preintegration.adapt_noise_window:=1", r"adapt_noise_window = 1: must be >= 2"),
    ("imu_preintegration.adapt_noise_max_factor:=0.5", r"adapt_noise_max_factor = 0.5: must be >= 1"),
    ("imu_preintegration.adapt_noise_gain:=0", r"adapt_noise_gain = 0.0: must be in \(0, 1\]"),
    ("imu_preintegration.adapt_noise:=maybe", r"adapt_noise = 'maybe'"),
    ("sensorQosReliability:=reliable_ish",
     r"sensorQosReliability = 'reliable_ish': must be one of best_effort, reliable"),
])
def test_invalid_values_name_the_parameter(override, match):
    with pytest.raises(ConfigError, match=match):
        load_params([], [override])


def test_unknown_parameter_suggests_the_close_name():
    with pytest.raises(ConfigError, match=r"did you mean 'N_SCAN'"):
        load_params([], ["N_SCANS:=16"])


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="cannot read parameter file"):
        load_params([tmp_path / "nope.yaml"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_params([bad])


def test_effective_params_round_trip(tmp_path):
    p = load_params([], ["N_SCAN:=64", "interval_policy.type:=adaptive"])
    out = tmp_path / "effective.yaml"
    write_params_yaml(p, out)
    assert flatten_params(load_params([out])) == flatten_params(p)


def test_parse_override_reads_yaml_values():
    assert parse_override("a:=[1, 2]") == ("a", [1, 2])
    assert parse_override("b:=text") == ("b", "text")
    with pytest.raises(ConfigError):
        parse_override("no_separator")


def test_defaults_validate():
    Params().validate()
