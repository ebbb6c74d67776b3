"""The README's code runs as printed: the quick start (on a short budget) and the custom sharing method."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback

from sb3_mapd import MAPDCallback, MultiAgentPPO, make_vec_env
from sb3_mapd.mapd import CVAEConfig, MAPDConfig

README = Path(__file__).resolve().parents[1] / "README.md"


def quick_start() -> str:
    match = re.search(r"## Quick start for SB3 users\n\n```python\n(.*?)```", README.read_text(), re.S)
    assert match is not None, "the README's quick start is gone"
    return match.group(1)


@pytest.mark.slow
def test_the_quick_start_trains_the_validated_madps_setting_in_a_fresh_interpreter():
    """The quick start as printed, in a fresh interpreter, with only the budget shortened to one rollout (6000
    timesteps) and fewer evaluation episodes: the model, the callback and the evaluation are the README's own."""
    code = quick_start()
    assert "MADPSCallback()" in code and "model.learn(2_000_000, callback=madps)" in code
    short = code.replace("model.learn(2_000_000,", "model.learn(6_000,").replace("n_eval_episodes=120", "n_eval_episodes=8")
    check = (
        "\nassert madps.start == 'seps_shallow' and madps.seps.clusters is not None\n"
        "assert model.num_timesteps == 6000 and model.device.type == 'cpu'\n"
        "import numpy as np\n"
        "np.testing.assert_array_equal(model.policy.sharing.shallow, madps.seps.clusters)  # the SePS start ran\n"
        "print('shallow copies', model.policy.sharing.n_copies('shallow'))\n"
    )
    result = subprocess.run([sys.executable, "-c", short + check], capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    lines = result.stdout.splitlines()
    float(lines[0])  # the mean return, printed first
    assert lines[-1].startswith("shallow copies ")


def test_the_custom_sharing_callback_of_the_readme_fuses_deep_copies():
    code = re.search(r"class FuseNearest.*?int\(sharing\.deep\[nearest\]\)\)\n", README.read_text(), re.S)
    assert code is not None, "the README example is gone"
    namespace = {"np": np, "BaseCallback": BaseCallback}
    exec(code.group(0), namespace)  # the README's own text, nothing else
    model = MultiAgentPPO(
        "MultiAgentPolicy", make_vec_env("6a_2c", n_envs=2, seed=0), init="different", n_steps=8, batch_size=96, n_epochs=1
    )
    mapd = MAPDCallback(measure_freq=96, window=8, n_samples=64, config=MAPDConfig(cvae=CVAEConfig(epochs=1)))
    model.learn(96 * 4, callback=[mapd, namespace["FuseNearest"](mapd, 1e9)])
    assert model.policy.sharing.n_copies("deep") < 6
    assert np.array_equal(model.policy.sharing.critic, model.policy.sharing.deep)
