"""The README's custom sharing method runs as printed."""

import re
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_mapd import MAPDCallback, MultiAgentPPO, make_vec_env
from sb3_mapd.mapd import CVAEConfig, MAPDConfig

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_custom_sharing_callback_of_the_readme_fuses_deep_copies():
    code = re.search(r"class FuseNearest.*?int\(sharing\.deep\[nearest\]\)\)\n", README.read_text(), re.S)
    assert code is not None, "the README example is gone"
    namespace = {"np": np, "BaseCallback": BaseCallback}
    exec(code.group(0), namespace)  # the README's own text, nothing else
    model = MultiAgentPPO(
        "MultiAgentPolicy", make_vec_env("6a_2c", n_envs=2, seed=0), init="different", n_steps=8, batch_size=96, n_epochs=1
    )
    mapd = MAPDCallback(every=16, window=8, n_samples=64, config=MAPDConfig(cvae=CVAEConfig(epochs=1)))
    model.learn(96 * 4, callback=[mapd, namespace["FuseNearest"](mapd, 1e9)])
    assert model.policy.sharing.n_copies("deep") < 6
    assert np.array_equal(model.policy.sharing.critic, model.policy.sharing.deep)
