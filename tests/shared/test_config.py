import pytest

from shared.config import Settings, env_overrides, load_settings, parse_overrides


def test_defaults_keep_everything_on_loopback():
    s = Settings()
    assert s.bus.multicast_scouting is False
    assert all("127.0.0.1" in e for e in (*s.bus.connect, *s.bus.listen))


def test_layers_file_then_environment_then_flags(tmp_path):
    f = tmp_path / "w.toml"
    f.write_text('log_level = "debug"\n[bus]\nfarm = "file"\nscale = "s-file"\n'
                 '[acquire]\nspeed = 4.0\nsim_cows = 3\n[store]\nrotate_s = 60\n')
    env = {"WALKWEIGH_BUS_SCALE": "s-env", "WALKWEIGH_ACQUIRE_SPEED": "8", "HOME": "/x"}
    s = load_settings(f, env, parse_overrides(["acquire.speed=16"]))
    assert (s.bus.farm, s.bus.scale) == ("file", "s-env")
    assert s.acquire.speed == 16.0 and s.acquire.sim_cows == 3
    assert s.store.rotate_s == 60.0 and s.log_level == "debug"


def test_config_file_from_environment(tmp_path):
    f = tmp_path / "w.toml"
    f.write_text('[bus]\nconnect = ["tcp/10.0.0.1:7447"]\n')
    s = load_settings(None, {"WALKWEIGH_CONFIG": str(f)})
    assert s.bus.connect == ("tcp/10.0.0.1:7447",)


@pytest.mark.parametrize("text, match", [
    ("[bus]\nfram = 'x'\n", "unknown key bus.fram"),
    ("[buss]\nfarm = 'x'\n", r"unknown section \[buss\]"),
    ("[acquire]\nspeed = 'fast'\n", "acquire.speed must be float"),
    ("[acquire]\nspeed = -1\n", "acquire.speed must be > 0"),
    ("[bus]\nmode = 'master'\n", "bus.mode must be peer, client or router"),
    ("[bus\n", "w.toml"),
    ("[segment]\ncrowd_tol_rel = 0\n", r"segment.crowd_tol_rel must be in \(0, 1\]"),
])
def test_bad_configuration_is_a_clear_error(tmp_path, text, match):
    f = tmp_path / "w.toml"
    f.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_settings(f, {})


def test_missing_file_and_bad_override():
    with pytest.raises(ValueError, match="does not exist"):
        load_settings("/nonexistent/w.toml", {})
    with pytest.raises(ValueError, match="section.key=value"):
        parse_overrides(["farm=x"])


def test_environment_names():
    assert env_overrides({"WALKWEIGH_STORE_DATA_DIR": "/d", "WALKWEIGH_CONFIG": "c", "OTHER": "1"}) == {
        "store": {"data_dir": "/d"}}
