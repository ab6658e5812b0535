"""The typed config: paper defaults, the shipped params file, and clear errors."""

import pytest

from flash_ros.config import ConfigError, PredictorConfig, field_specs, flatten, from_flat, load_config


def test_defaults_are_the_papers_values():
    cfg = PredictorConfig()
    t, i, f = cfg.trajectory, cfg.inference, cfg.features
    assert (t.lookahead, t.k_speed, t.k_steer, t.tau, t.max_accel, t.max_jerk) == (10.0, 2.0, 2.0, 5, 6.0, 10.0)
    assert (i.sigma_x, i.sigma_y, i.sigma_phi, i.lam, i.max_alpha, i.gamma) == (0.4, 0.4, 0.15, 0.5, 0.0, 0.1)
    assert (f.radius, f.max_front, f.max_side) == (60.0, 3, 3)


def test_shipped_params_file_matches_the_dataclass_defaults(repo_root):
    assert flatten(load_config(repo_root / 'config' / 'predictor.yaml')) == flatten(PredictorConfig())


def test_every_parameter_has_a_doc_and_numbers_have_ranges():
    for name, spec in field_specs().items():
        assert spec.metadata.get('doc'), name
        if isinstance(spec.default, (int, float)) and not isinstance(spec.default, bool):
            assert spec.metadata['min'] is not None and spec.metadata['max'] is not None, name


@pytest.mark.parametrize('values, message', [
    ({'trajectory.lookahead': -1.0}, 'trajectory.lookahead=-1.0 is outside'),
    ({'inference.gamma': 'high'}, 'inference.gamma must be float'),
    ({'trajectory.tau': 2.5}, 'trajectory.tau must be int'),
    ({'nope': 1}, "unknown parameter 'nope'"),
    ({'site': 'a99'}, "site must be 'us101' or 'i80'"),
    ({'method': 'lstm'}, 'method must be flash, cv or da'),
])
def test_bad_values_are_rejected_with_the_parameter_name(values, message):
    with pytest.raises(ConfigError, match=message):
        from_flat(values, 'test.yaml')


def test_ints_are_accepted_for_floats_and_nested_yaml_loads(tmp_path):
    path = tmp_path / 'c.yaml'
    path.write_text('trajectory:\n  lookahead: 12\ninference: {gamma: 0.2}\n')
    cfg = load_config(path)
    assert cfg.trajectory.lookahead == 12.0 and isinstance(cfg.trajectory.lookahead, float)
    assert cfg.inference.gamma == 0.2


def test_missing_and_invalid_files_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match='missing.yaml: config file not found'):
        load_config(tmp_path / 'missing.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('a: [1, 2\n')
    with pytest.raises(ConfigError, match='bad.yaml: not valid YAML'):
        load_config(bad)
