//! Every example config in the repo is a fixture: the valid ones load, the invalid ones fail
//! with a message naming the key (ClementTsang/bottom's habit).

use std::path::Path;

use dpoom::config::Config;

#[test]
fn shipped_config_is_valid_and_equals_the_defaults() {
    let cfg = Config::load(Path::new("config/dpoom.toml")).expect("config/dpoom.toml loads");
    assert_eq!(
        cfg,
        Config::default(),
        "config/dpoom.toml must document the built-in defaults"
    );
}

#[test]
fn valid_fixture_loads_with_overrides() {
    let cfg = Config::load(Path::new("tests/fixtures/config/valid_slow_robot.toml")).unwrap();
    assert_eq!(cfg.robot.max_linear_mps, 0.15);
    assert_eq!(cfg.camera.width_px, 640);
    assert_eq!(cfg.robot.wheel_separation_m, Config::default().robot.wheel_separation_m);
}

#[test]
fn invalid_fixtures_are_rejected_with_the_key_named() {
    for (file, needle) in [
        ("invalid_unknown_key.toml", "wheel_separation"),
        ("invalid_range.toml", "camera.max_range_m"),
        ("invalid_syntax.toml", "invalid_syntax.toml"),
    ] {
        let path = Path::new("tests/fixtures/config").join(file);
        let err = Config::load(&path).expect_err(file).to_string();
        assert!(err.contains(needle), "{file}: {err}");
    }
    let err = Config::load(Path::new("tests/fixtures/config/missing.toml"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("missing.toml"), "{err}");
}
