"""Zoo-format configs: reading, merging and checking them, and running no code from them."""

from pathlib import Path

import pytest
from torch import nn

import sb3_mapd.experiments.zoo as zoo
from sb3_mapd.experiments.zoo import ALGOS, CONFIG_DIR, ConfigError, build_run_config, parse_overrides, parse_policy_kwargs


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
        build_run_config(algo, "6a_2c_hetero", conf=own)


#: agents of the SMAX maps of the shipped configs
SMAX_AGENTS = {"smax:3m": 3, "smax:3s5z_vs_3s6z": 8, "smax:6h_vs_8z": 6}


@pytest.mark.parametrize("algo", ALGOS)
def test_shipped_configs_cover_the_smax_maps_with_one_setting(algo):
    from sb3_mapd.experiments.specs import madps_config_kwargs

    for env, n_agents in SMAX_AGENTS.items():
        config = build_run_config(algo, env)
        kwargs = config.model_kwargs
        assert config.n_envs == 32 and kwargs["n_steps"] == 128  # 4096 env steps per update
        assert 4 * kwargs["batch_size"] == config.n_envs * kwargs["n_steps"] * n_agents  # 4 minibatches, as JaxMARL's IPPO
        assert config.n_timesteps == 2_000_000 * n_agents  # 2M env steps, as the comment says
        lr = kwargs["learning_rate"]  # 0.004 annealed linearly to 0 over the budget
        assert (lr(1.0), lr(0.5), lr(0.0)) == pytest.approx((0.004, 0.002, 0.0))
        assert (kwargs["gamma"], kwargs["gae_lambda"], kwargs["clip_range"]) == (0.99, 0.95, 0.05)
        assert (kwargs["vf_coef"], kwargs["max_grad_norm"], kwargs["ent_coef"]) == (0.5, 0.25, 0.01)
        assert kwargs["n_epochs"] == 4 and config.env_kwargs == {}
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
        (
            "sb3_mapd.experiments.zoo.read_hyperparams: {path: MARKER, env: x}",
            "is not a stable_baselines3 BaseCallback subclass",
        ),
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


def test_the_madps_config_names_the_validated_callback_and_the_papers_start():
    from sb3_mapd import MADPSCallback
    from sb3_mapd.experiments.specs import build_config, parse_method

    for scenario in ("15a_3c", "30a_5c_super", "smax:3m"):
        config = build_run_config("madps", scenario)
        (callback,) = config.callbacks
        assert isinstance(callback, MADPSCallback) and callback.settings() == MADPSCallback().settings()
        assert config.model_kwargs["sharing"] == "madps" and callback.start == "seps_shallow"
    # a spec changes the callback's start or setting, and the model's sharing
    (callback,) = build_config(*parse_method("madps[start=seps]"), "15a_3c", None).callbacks
    assert callback.start == "seps" and callback.seps.groups == ("shallow", "deep", "critic")
    config = build_config(*parse_method("madps[start=model,sharing=nps]"), "15a_3c", None)
    (callback,) = config.callbacks
    assert callback.start == "model" and callback.seps is None and config.model_kwargs["sharing"] == "nps"
    with pytest.raises(ConfigError, match=r"madps\[sharing=nps\] without start.*madps\[start=model,sharing=nps\]"):
        build_config(*parse_method("madps[sharing=nps]"), "15a_3c", None)
    (callback,) = build_config(*parse_method("madps[setting=paper]"), "15a_3c", None).callbacks
    assert callback.settings() == MADPSCallback.paper().settings()
    (callback,) = build_config(*parse_method("madps[round_freq=5000,warmup_timesteps=0]"), "15a_3c", None).callbacks
    assert (callback.round_freq, callback.warmup_timesteps, callback.start) == (5000, 0, "seps_shallow")


def test_sepss_config_and_madpss_start_cluster_alike():
    from sb3_mapd import MADPSCallback

    (seps,) = build_run_config("seps", "30a_5c").callbacks
    start = MADPSCallback().seps
    assert {**seps.describe(), "groups": None} == {**start.describe(), "groups": None}
    assert build_run_config("seps", "30a_5c").model_kwargs["sharing"] == "fps"


@pytest.mark.parametrize("sharing", ["seps", "seps_shallow"])
def test_a_seps_start_is_the_callbacks_not_a_sharing(sharing):
    with pytest.raises(ConfigError, match=rf"sharing='{sharing}'.*sb3_mapd.MADPSCallback: {{start: {sharing}}}"):
        build_run_config("madps", "15a_3c", overrides={"sharing": sharing})
    with pytest.raises(ConfigError, match=r"sharing='seps_deep': expected one of \['nps', 'fps', 'fps_id', 'madps'\]"):
        build_run_config("madps", "15a_3c", overrides={"sharing": "seps_deep"})
    with pytest.raises(ConfigError, match=r"unknown hyperparameter key\(s\) \['seps_groups'\]"):
        build_run_config("nps", "15a_3c", overrides={"seps_groups": "shallow"})


@pytest.mark.parametrize("algo", ALGOS)
def test_budgets_scale_with_the_number_of_agents(algo):
    for scenario, expected in (("15a_3c", 2_000_000), ("30a_3c", 4_000_000), ("30a_5c_super", 4_000_000)):
        assert build_run_config(algo, scenario).n_timesteps == expected
    for env, n_agents in SMAX_AGENTS.items():
        assert build_run_config(algo, env).n_timesteps == 2_000_000 * n_agents
    # a budget given explicitly is used as it is
    assert build_run_config(algo, "30a_3c", overrides={"n_timesteps": 1000}).n_timesteps == 1000


@pytest.mark.parametrize("algo", ALGOS)
def test_a_scenario_without_an_entry_takes_its_familys_default_and_says_so(algo, caplog, tmp_path):
    with caplog.at_level("WARNING", logger="sb3_mapd.experiments.zoo"):
        config = build_run_config(algo, "24a_4c")
    assert config.entry == "default" and config.n_timesteps == 3_200_000  # 2e6 x 24 / 15
    assert caplog.messages == [
        f"{algo}.yml has no entry for 24a_4c: using its 'default' entry (3200000 timesteps for 24 agents)"
    ]
    caplog.clear()
    with caplog.at_level("WARNING", logger="sb3_mapd.experiments.zoo"):
        smax = build_run_config(algo, "smax:2s3z")
    assert smax.entry == "smax_default" and smax.n_timesteps == 2_000_000 * 5 and len(caplog.messages) == 1
    caplog.clear()
    with caplog.at_level("WARNING", logger="sb3_mapd.experiments.zoo"):
        assert build_run_config(algo, "15a_3c").entry == "15a_3c"
        assert build_run_config(algo, "15a_3c_hetero").entry == "15a_3c"
    assert caplog.messages == []
    assert build_run_config(algo, "24a_4c").model_kwargs == build_run_config(algo, "15a_3c").model_kwargs
    own = write_config(tmp_path, "15a_3c: {n_envs: 1, n_timesteps: 100}\n")
    with pytest.raises(ConfigError, match="scenario '24a_4c' not in config file .*, nor a 'default' entry"):
        build_run_config(algo, "24a_4c", conf=own)
