"""Bounded inputs: config files over 1 MiB and YAML aliases that expand past 100,000 values are refused fast, in one
line; error messages show user values cut short; a dead Ray address fails within the connect timeout."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sb3_mapd.cli import main
from sb3_mapd.experiments.bounded import MAX_CONFIG_BYTES, SHOWN_CHARS, InputBoundError, load_yaml, shown
from sb3_mapd.experiments.compare import RAY_CONNECT_TIMEOUT, check_ray_address
from sb3_mapd.experiments.specs import parse_method
from sb3_mapd.experiments.zoo import ALGOS, CONFIG_DIR, ConfigError, build_run_config, parse_overrides

ENTRY = "15a_3c:\n  n_envs: 1\n  n_timesteps: 96\n"


def laughs_flow(levels: int = 9, name: str = "lol") -> str:
    """A "billion laughs" document in flow style: ``levels`` anchors of ten aliases each (10**levels strings)."""
    lines = [f"{name}0: &{name}0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"{name}{k}: &{name}{k} [{', '.join([f'*{name}{k - 1}'] * 10)}]" for k in range(1, levels)]
    return "\n".join(lines) + "\n"


def laughs_block(levels: int = 9) -> str:
    """The same in block style: no commas or brackets, so that it fits in a method spec's value."""
    lines = ["l0: &l0 x"]
    for k in range(1, levels):
        lines.append(f"l{k}: &l{k}")
        lines += [f"  - *l{k - 1}"] * 10
    return "\n".join(lines) + "\n"


def test_the_shipped_configs_keep_their_merge_keys_and_shared_callbacks():
    for algo in ALGOS:
        config = build_run_config(algo, "15a_3c")  # every 15a_3c entry is `*default`, madps's callback `*madps_callback`
        assert config.n_timesteps > 0
    assert load_yaml("a: &a {x: 1}\nb:\n  <<: *a\n  y: 2\n", "doc") == {"a": {"x": 1}, "b": {"x": 1, "y": 2}}
    for path in CONFIG_DIR.glob("*.yml"):
        load_yaml(path.read_text(), str(path), max_nodes=2_000)  # well within the bound


def test_a_billion_laughs_config_is_refused_fast_in_one_line(tmp_path: Path):
    path = tmp_path / "laughs.yml"
    path.write_text(ENTRY + laughs_flow())  # a valid entry beside the bomb: accepted, and the bomb kept, until now
    start = time.perf_counter()
    with pytest.raises(ConfigError, match=r"laughs\.yml' expands past 100000 values through its YAML aliases") as info:
        build_run_config("nps", "15a_3c", conf=path)
    assert time.perf_counter() - start < 0.5
    assert "\n" not in str(info.value)


@pytest.mark.slow
def test_a_billion_laughs_entry_fails_the_cli_in_one_line_instead_of_hanging(tmp_path: Path):
    """The bomb as the scenario's entry: its error message used to format the expanded value (10**9 strings)."""
    path = tmp_path / "laughs.yml"
    path.write_text(laughs_flow(name="x") + "15a_3c: *x8\n")
    argv = ["train", "--algo", "nps", "--env", "15a_3c", "--conf", str(path), "--n-timesteps", "96"]
    try:
        result = subprocess.run([sys.executable, "-m", "sb3_mapd", *argv], capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail("a billion-laughs config hangs the CLI")
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "expands past 100000 values" in result.stderr and "Traceback" not in result.stderr


def test_an_alias_inside_its_own_value_is_refused():
    with pytest.raises(InputBoundError, match="alias inside the value it refers to"):
        load_yaml("a: &a [1, *a]\n", "doc")


def test_a_config_over_the_size_limit_is_refused_unparsed(tmp_path: Path, capsys):
    path = tmp_path / "big.yml"
    path.write_text(ENTRY + "# padding\n" * (MAX_CONFIG_BYTES // 10 + 1))  # valid YAML, just large
    with pytest.raises(ConfigError, match=rf"big\.yml' is larger than {MAX_CONFIG_BYTES} bytes"):
        build_run_config("nps", "15a_3c", conf=path)
    assert main(["train", "--algo", "nps", "--env", "15a_3c", "--conf", str(path), "--n-timesteps", "96"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is larger than 1048576 bytes" in err
    path.write_text(ENTRY + "# padding\n" * (MAX_CONFIG_BYTES // 20))  # under the limit: read as before
    assert build_run_config("nps", "15a_3c", conf=path).n_timesteps == 96


def test_params_values_and_method_specs_refuse_alias_bombs():
    start = time.perf_counter()
    with pytest.raises(ConfigError, match=r"--params entry 'bomb' expands past"):
        parse_overrides(["bomb:" + laughs_flow()])
    with pytest.raises(ConfigError, match=r"--env-kwargs entry 'bomb' expands past"):
        parse_overrides(["bomb:" + laughs_flow()], "--env-kwargs")
    with pytest.raises(ConfigError, match=r"method .*: value of 'x' expands past"):
        parse_method("nps[x=" + laughs_block() + "]")
    assert time.perf_counter() - start < 0.5
    assert parse_overrides(["n_envs:2", "a:&x [1]"]) == {"n_envs": 2, "a": [1]}  # a small anchor is still fine


@pytest.mark.parametrize(
    "conf, message",
    [
        ("15a_3c:\n  n_envs: 1\n  n_timesteps: 96\n  n_steps: '{long}'\n", "n_steps="),
        ("15a_3c: '{long}'\n", "must be a mapping, got"),
        ("15a_3c:\n  n_envs: 1\n  n_timesteps: 96\n  policy_kwargs: '{long}'\n", "policy_kwargs="),
        ("15a_3c:\n  n_envs: 1\n  n_timesteps: 96\n  sharing: '{long}'\n", "sharing="),
        ("15a_3c:\n  n_envs: 1\n  n_timesteps: 96\n  callback: ['{long}']\n", "callback "),
        ("15a_3c:\n  n_envs: 1\n  n_timesteps: 96\n  '{key}': 1\n", "unknown hyperparameter key(s)"),
    ],
)
def test_error_messages_show_user_values_cut_short(tmp_path: Path, conf: str, message: str):
    long = "x" * 200_000
    path = tmp_path / "long.yml"
    path.write_text(conf.replace("{long}", long).replace("{key}", long[:1000]))  # YAML keys are 1024 characters at most
    with pytest.raises(ConfigError) as info:
        build_run_config("nps", "15a_3c", conf=path)
    text = str(info.value)
    assert message in text and "xxx" in text and len(text) < 600, text[:300]


def test_shown_cuts_long_and_widely_shared_values():
    assert shown("abc") == "'abc'" and shown({"a": 1}) == "{'a': 1}"
    assert len(shown("x" * 10**6)) <= SHOWN_CHARS
    shared: list = ["x"]
    for _ in range(60):  # 2**60 strings once expanded: repr would never end
        shared = [shared, shared]
    start = time.perf_counter()
    assert len(shown(shared)) <= SHOWN_CHARS and time.perf_counter() - start < 0.1


def _unused_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]  # closed again: nothing listens there


def test_a_dead_ray_address_fails_within_the_connect_timeout():
    port = _unused_port()
    start = time.perf_counter()
    with pytest.raises(ConfigError, match=rf"address='127\.0\.0\.1:{port}': no Ray cluster answers there within"):
        check_ray_address(f"127.0.0.1:{port}")
    assert time.perf_counter() - start < RAY_CONNECT_TIMEOUT
    with pytest.raises(ConfigError, match="expected host:port"):
        check_ray_address("127.0.0.1:http")
    with socket.socket() as server:  # a port that accepts connections passes the check
        server.bind(("127.0.0.1", 0))
        server.listen()
        check_ray_address(f"127.0.0.1:{server.getsockname()[1]}")


def test_compare_with_a_dead_ray_address_exits_2_before_any_run(tmp_path: Path, capsys):
    port = _unused_port()
    argv = ["compare", "--env", "15a_3c", "--methods", "nps", "--seeds", "1", "--backend", "ray", "--address"]
    assert main([*argv, f"127.0.0.1:{port}", "--out", str(tmp_path / "out"), "--runs", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--address '127.0.0.1:{port}': no Ray cluster answers there" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_compare_with_a_dead_ray_address_exits_2_in_one_line_instead_of_retrying(tmp_path: Path):
    argv = ["compare", "--env", "15a_3c", "--methods", "nps", "--seeds", "1", "--backend", "ray", "--address"]
    argv += ["127.0.0.1:1", "--out", str(tmp_path / "out"), "--runs", str(tmp_path / "runs")]
    start = time.perf_counter()
    try:
        result = subprocess.run([sys.executable, "-m", "sb3_mapd", *argv], capture_output=True, text=True, timeout=90)
    except subprocess.TimeoutExpired:
        pytest.fail("compare --address <dead address> retries past 90 s")
    assert time.perf_counter() - start < 60
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "--address '127.0.0.1:1': no Ray cluster answers there within 10 s" in result.stderr
    assert not (tmp_path / "out").exists()
