"""Zoo-format configs: reading, merging and checking them, and running no code from them."""

from pathlib import Path

import pytest
from torch import nn

import sb3_mapd.zoo as zoo
from sb3_mapd.zoo import ALGOS, CONFIG_DIR, ConfigError, build_run_config, parse_overrides, parse_policy_kwargs


def write_config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "conf.yml"
    path.write_text(text)
    return path


def test_shipped_configs_cover_the_six_paper_scenarios():
    scenarios = ["15a_3c", "30a_3c", "30a_5c", "30a_5c_super", "15a_3c_shuffle", "30a_3c_shuffle"]
    for path in sorted(CONFIG_DIR.glob("*.yml")):
        assert path.stem in ALGOS
        for scenario in scenarios:
            config = build_run_config(path.stem, scenario)
            assert config.n_envs >= 1 and config.n_timesteps >= 1


@pytest.mark.parametrize("algo", ALGOS)
def test_a_hetero_scenario_takes_its_base_scenarios_entry(algo, tmp_path):
    for scenario in ["15a_3c", "30a_5c_super"]:
        base, hetero = build_run_config(algo, scenario), build_run_config(algo, f"{scenario}_hetero")
        assert (hetero.n_timesteps, hetero.n_envs, hetero.model_kwargs.keys()) == (
            base.n_timesteps,
            base.n_envs,
            base.model_kwargs.keys(),
        )
    own = tmp_path / "own.yml"
    own.write_text("15a_3c: {n_envs: 1, n_timesteps: 100}\n15a_3c_hetero: {n_envs: 1, n_timesteps: 200}\n")
    assert build_run_config(algo, "15a_3c_hetero", conf=own).n_timesteps == 200  # an entry of its own wins
    with pytest.raises(ConfigError, match="scenario '6a_2c_hetero' not in config file"):
        build_run_config(algo, "6a_2c_hetero")


#: agents of the SMAX maps of the shipped configs
SMAX_AGENTS = {"smax:3m": 3, "smax:3s5z_vs_3s6z": 8, "smax:6h_vs_8z": 6}


@pytest.mark.parametrize("algo", ALGOS)
def test_shipped_configs_cover_the_smax_maps_with_one_setting(algo):
    from sb3_mapd.experiments.specs import madps_config_kwargs

    for env, n_agents in SMAX_AGENTS.items():
        config = build_run_config(algo, env)
        kwargs = config.model_kwargs
        assert config.n_envs == 32 and kwargs["n_steps"] == 100  # 3200 env steps per update, as MAPPO's 8 x 400
        assert kwargs["batch_size"] == config.n_envs * kwargs["n_steps"] * n_agents  # one minibatch: the whole rollout
        assert config.n_timesteps == 2_000_000 * n_agents  # 2M env steps, as the comment says
        assert (kwargs["learning_rate"], kwargs["gamma"], kwargs["gae_lambda"], kwargs["clip_range"]) == (
            5e-4,
            0.99,
            0.95,
            0.2,
        )
        assert kwargs["n_epochs"] == 5 and config.env_kwargs == {}
        # the sharing method's callbacks are those of the colored spread scenarios: one setting for everything
        spread = build_run_config(algo, "15a_3c")
        assert kwargs["sharing"] == spread.model_kwargs["sharing"]
        assert [type(cb) for cb in config.callbacks] == [type(cb) for cb in spread.callbacks]
        assert madps_config_kwargs(algo, env) == madps_config_kwargs(algo, "15a_3c")
    if algo == "seps":
        (seps,) = build_run_config(algo, "smax:3m").callbacks
        (spread_seps,) = build_run_config(algo, "15a_3c").callbacks
        assert seps.describe() == spread_seps.describe()


def test_float_tags_strings_and_linear_schedules(tmp_path):
    path = write_config(
        tmp_path,
        "6a_2c:\n  n_envs: 2\n  n_timesteps: !!float 1e4\n  learning_rate: lin_0.001\n  ent_coef: 1e-3\n"
        '  policy_kwargs: "dict(shallow_arch=[32], activation_fn=nn.Tanh)"\n',
    )
    config = build_run_config("nps", "6a_2c", conf=path)
    assert config.n_timesteps == 10_000
    assert config.model_kwargs["ent_coef"] == pytest.approx(1e-3)  # PyYAML reads a bare 1e-3 as a string
    schedule = config.model_kwargs["learning_rate"]
    assert schedule(1.0) == pytest.approx(1e-3) and schedule(0.5) == pytest.approx(5e-4)
    assert config.model_kwargs["policy_kwargs"]["shallow_arch"] == [32]
    assert config.model_kwargs["sharing"] == "nps"


def test_params_override_the_file(tmp_path):
    overrides = parse_overrides(["n_steps:8", "learning_rate:lin_0.01", "init:different"])
    config = build_run_config("fps", "15a_3c", overrides=overrides)
    assert config.model_kwargs["n_steps"] == 8 and config.model_kwargs["init"] == "different"
    assert config.model_kwargs["learning_rate"](1.0) == pytest.approx(0.01)


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "6a_2c:\n  n_envs: 2\n  n_timesteps: 100\n  learnin_rate: 0.1\n",
            r"unknown hyperparameter key\(s\) \['learnin_rate'\]",
        ),
        ("6a_2c:\n  n_envs: 2\n", "lack 'n_timesteps'"),
        ("6a_2c: [1, 2\n", "not valid YAML"),
        ("6a_2c:\n  n_envs: 2\n  n_timesteps: 100\n  gamma: lin_x\n", "linear schedules apply only"),
        ("6a_2c:\n  n_envs: 2\n  n_timesteps: 100\n  n_steps: many\n", "n_steps='many'"),
        ("other:\n  n_envs: 2\n", "scenario '6a_2c' not in config file"),
    ],
)
def test_malformed_configs_raise_config_errors(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message):
        build_run_config("nps", "6a_2c", conf=write_config(tmp_path, text))


def test_policy_kwargs_strings_are_read_not_run():
    kwargs = parse_policy_kwargs("dict(shallow_arch=[64, 64], activation_fn=nn.Tanh, optimizer_class=th.optim.SGD, x=-1e-3)")
    assert kwargs["shallow_arch"] == [64, 64] and kwargs["activation_fn"] is nn.Tanh and kwargs["x"] == -1e-3
    assert kwargs["optimizer_class"].__name__ == "SGD"
    assert parse_policy_kwargs('{"deep_arch": (32,), "flag": True, "none": None}') == {
        "deep_arch": (32,),
        "flag": True,
        "none": None,
    }


@pytest.mark.parametrize(
    "text",
    [
        "th.__builtins__['__import__']('os').system('touch {marker}')",
        "dict(a=__import__('os').system('touch {marker}'))",
        "dict(a=open('{marker}', 'w'))",
        "dict(a=nn.Module.__subclasses__())",
        "dict(a=nn.functional.relu)",
        "dict(a=th.tensor([1]))",
        "dict(**{{'a': 1}})",
        "dict(a=[x for x in ()])",
        "dict(a=lambda: 0)",
        "dict(a=nn.__dict__)",
    ],
)
def test_policy_kwargs_that_would_run_code_are_refused(tmp_path, text):
    marker = tmp_path / "ran"
    with pytest.raises(ConfigError, match="is not accepted|expected a dict"):
        parse_policy_kwargs(text.format(marker=marker))
    assert not marker.exists()


@pytest.mark.parametrize(
    "entry, message",
    [
        ("os.system: {command: 'touch MARKER'}", "only callbacks of sb3_mapd"),
        ('builtins.exec: {source: \'open("MARKER", "w")\'}', "only callbacks of sb3_mapd"),
        ("sb3_mapd.zoo.read_hyperparams: {path: MARKER, env: x}", "is not a stable_baselines3 BaseCallback subclass"),
        ("stable_baselines3.common.callbacks.EveryNTimesteps: {n_steps: 0}", "EveryNTimesteps"),
    ],
)
def test_config_callbacks_are_checked_before_anything_is_called(tmp_path, monkeypatch, entry, message):
    monkeypatch.chdir(tmp_path)
    text = f"6a_2c:\n  n_envs: 2\n  n_timesteps: 100\n  callback:\n    - {entry}\n"
    with pytest.raises(ConfigError, match=message):
        build_run_config("nps", "6a_2c", conf=write_config(tmp_path, text))
    assert not (tmp_path / "MARKER").exists()


def test_linear_schedules_are_sb3s():
    schedule = zoo._number("learning_rate", "lin_0.5")
    assert schedule(1.0) == 0.5 and schedule(0.25) == pytest.approx(0.125) and schedule(0.0) == 0.0


def test_the_seps_starts_put_the_shipped_seps_callback_first(tmp_path):
    from sb3_mapd import MADPSCallback
    from sb3_mapd.experiments.specs import build_config, parse_method
    from sb3_mapd.seps.callback import SePSCallback

    seps = build_run_config("seps", "30a_5c")
    (shipped,) = seps.callbacks
    for scenario in ["15a_3c", "30a_5c", "smax:3m"]:
        # the shipped MADPS config starts from the paper's start within SePS's clusters
        config = build_run_config("madps", scenario)
        assert config.model_kwargs["sharing"] == "madps"  # deep and critic: one copy per agent
        assert [type(cb) for cb in config.callbacks] == [SePSCallback, MADPSCallback]
        assert config.callbacks[0].groups == ("shallow",)
        assert {**config.callbacks[0].describe(), "groups": None} == {**shipped.describe(), "groups": None}
        assert {key: value for key, value in config.model_kwargs.items() if key != "sharing"} == {
            key: value for key, value in build_run_config("seps", scenario).model_kwargs.items() if key != "sharing"
        }
        # the same run as the spec it replaced (the records of that spec are the config's)
        spec = build_config(*parse_method("madps[sharing=madps,seps_groups=shallow]"), scenario, None)
        assert spec.model_kwargs == config.model_kwargs
        assert [cb.describe() for cb in spec.callbacks[:1]] == [cb.describe() for cb in config.callbacks[:1]]
        # sharing: seps, SePS's clusters in every group on one copy
        config = build_run_config("madps", scenario, overrides={"sharing": "seps"})
        assert config.model_kwargs["sharing"] == "fps"
        assert [type(cb) for cb in config.callbacks] == [SePSCallback, MADPSCallback]
        assert config.callbacks[0].describe() == shipped.describe()
    # any other start goes to the model, and no SePS callback runs
    for start in ["nps", "madps", "fps"]:
        config = build_run_config("madps", "15a_3c", overrides={"sharing": start})
        assert config.model_kwargs["sharing"] == start
        assert [type(cb) for cb in config.callbacks] == [MADPSCallback]
    # --params sharing:seps / seps_shallow on another algo's config: the SePS starts there too
    config = build_run_config("nps", "15a_3c", overrides={"sharing": "seps"})
    assert config.model_kwargs["sharing"] == "fps" and [type(cb) for cb in config.callbacks] == [SePSCallback]
    config = build_run_config("nps", "15a_3c", overrides={"sharing": "seps_shallow"})
    assert config.model_kwargs["sharing"] == "madps" and config.callbacks[0].groups == ("shallow",)
    # a config that lists its own SePS callback keeps it, placed first; seps_shallow sets its groups
    starts = (("seps", "fps", ("shallow", "deep", "critic")), ("seps_shallow", "madps", ("shallow",)))
    for start, model_start, groups in starts:
        own = write_config(
            tmp_path,
            f"15a_3c: {{n_envs: 1, n_timesteps: 100, sharing: {start}, callback: "
            "[sb3_mapd.MADPSCallback, {sb3_mapd.SePSCallback: {pretrain_steps: 7}}]}\n",
        )
        config = build_run_config("madps", "15a_3c", conf=own)
        assert [type(cb) for cb in config.callbacks] == [SePSCallback, MADPSCallback]
        assert config.callbacks[0].pretrain_steps == 7 and config.model_kwargs["sharing"] == model_start
        assert config.callbacks[0].groups == groups
    # ... but refuses one that names other groups than seps_shallow's
    own = write_config(
        tmp_path,
        "15a_3c: {n_envs: 1, n_timesteps: 100, sharing: seps_shallow, callback: "
        "[{sb3_mapd.SePSCallback: {groups: [deep]}}]}\n",
    )
    with pytest.raises(ConfigError, match=r"sharing: seps_shallow sets SePS's clusters on the groups \['shallow'\]"):
        build_run_config("madps", "15a_3c", conf=own)
    # seps_groups puts the SePS callback first on any start, from --params or a config's list, on the groups it names
    config = build_run_config("nps", "15a_3c", overrides={"seps_groups": "shallow+critic"})
    assert config.model_kwargs["sharing"] == "nps" and config.callbacks[0].groups == ("shallow", "critic")
    listed = write_config(tmp_path, "15a_3c: {n_envs: 1, n_timesteps: 100, sharing: madps, seps_groups: [shallow]}\n")
    (callback,) = build_run_config("madps", "15a_3c", conf=listed).callbacks
    assert isinstance(callback, SePSCallback) and callback.groups == ("shallow",)
    with pytest.raises(ConfigError, match=r"seps_groups=\['actor'\]: groups="):
        build_run_config("nps", "15a_3c", overrides={"seps_groups": ["actor"]})
    # an unknown start is refused before any model is built, naming the starts a config may use
    with pytest.raises(ConfigError, match=r"sharing='seps_deep': expected one of \['nps', 'fps', 'fps_id', 'madps', 'seps', "):
        build_run_config("madps", "15a_3c", overrides={"sharing": "seps_deep"})
    # a scenario the shipped seps.yml lacks: SePS's defaults
    other = write_config(tmp_path, "6a_2c: {n_envs: 1, n_timesteps: 100, sharing: seps}\n")
    (callback,) = build_run_config("madps", "6a_2c", conf=other).callbacks
    assert isinstance(callback, SePSCallback) and callback.describe() == SePSCallback().describe()


def test_a_spec_puts_the_shipped_seps_callback_first_on_the_groups_it_names():
    from sb3_mapd.experiments.specs import build_config, parse_method
    from sb3_mapd.seps.callback import SePSCallback

    config = build_config(*parse_method("madps[sharing=madps,seps_groups=shallow]"), "30a_5c", None)
    seps, madps = config.callbacks
    assert isinstance(seps, SePSCallback) and seps.groups == ("shallow",)
    assert config.model_kwargs["sharing"] == "madps"  # deep and critic start with one copy per agent
    (shipped,) = build_run_config("seps", "30a_5c").callbacks
    assert {**seps.describe(), "groups": None} == {**shipped.describe(), "groups": None}  # clustered as SePS does
    # on a SePS start the spec's callback replaces the one of the start, in first place
    config = build_config(*parse_method("madps[seps_groups=shallow+critic]"), "15a_3c", None)
    assert [type(cb).__name__ for cb in config.callbacks] == ["SePSCallback", "MADPSCallback"]
    assert config.callbacks[0].groups == ("shallow", "critic")
    for bad, message in (("shallow+actor", "seps_groups='shallow\\+actor': groups="), ("1", "seps_groups=1: expected")):
        with pytest.raises(ConfigError, match=message):
            build_config(*parse_method(f"madps[seps_groups={bad}]"), "15a_3c", None)
