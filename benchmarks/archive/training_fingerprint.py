"""Fingerprints of seeded training: has a code change altered what the comparison runs would train?

The sharing comparison (``benchmarks/full_comparison.sh``) takes hours, and its records must hold for the code that is
submitted. This script trains every method of the comparison briefly with the zoo configs (MADPS with a shortened
schedule, so that its rounds fuse within the budget) and hashes the policy's parameters, the optimizer state (the
moments of layers that hold only the copies in use laid out over every copy, as the code before stored copies kept
them) and the final assignments. Run it on the commit of the runs and on the new code (``PYTHONPATH`` pointing at each
checkout) and compare: equal hashes mean the change trains bit for bit as the runs did.

Usage::

    PYTHONPATH=<checkout of the runs' commit> python benchmarks/training_fingerprint.py --out old.json
    PYTHONPATH=<new checkout> python benchmarks/training_fingerprint.py --out new.json --against old.json

The floats of training depend on the machine as well as on the code: MKL picks its matrix kernels by CPU, so the same
commit fingerprints differently on another CPU model (on an AMD EPYC none of the 20 fingerprints of an Intel Xeon's
run of the same code were equal). Each file records the CPU and the library versions it was made with (``machine``);
``--against`` a file of another machine says so and compares nothing (files without the record, all made on an Intel
Xeon, are compared with a warning). Make both files on one machine.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import torch as th

#: (scenario, agent-steps) of the short runs.
SCENARIOS = (("15a_3c", 60_000), ("30a_5c_super", 120_000))
#: FPS started from one copy per color (the state MADPS and SePS reach): the short runs of the methods above do not
#: reach it, and its layers take their own path (one matrix per block of agents on one copy).
COLORS = "fps started from the colors"
#: The methods of the comparison; MADPS rounds every 1000 env steps from the start so that it fuses within the budget,
#: from its config's start (the paper's start within SePS's clusters), from SePS's clusters in every group and from
#: independent copies.
METHODS = (
    "nps",
    "fps",
    "fps_id",
    "seps",
    "madps[warmup=1000,every=1000]",
    "madps[sharing=seps,warmup=1000,every=1000]",
    "madps[sharing=seps,rule=paper,warmup=1000,every=1000]",
    "madps[sharing=nps,warmup=1000,every=1000]",
    "madps[sharing=nps,rule=paper,warmup=1000,every=1000]",
    COLORS,
)
#: The names two of them had in fingerprint files written while the config started from SePS's clusters in every
#: group (``sharing: seps``); there the config's own entry, from ``sharing: seps_shallow``, has no counterpart.
FORMER_NAMES = {
    "madps[sharing=seps,warmup=1000,every=1000]": "madps[warmup=1000,every=1000]",
    "madps[sharing=seps,rule=paper,warmup=1000,every=1000]": "madps[rule=paper,warmup=1000,every=1000]",
}


def fingerprint(scenario: str, spec: str, timesteps: int, seed: int = 3) -> dict[str, Any]:
    """Train one method briefly and hash what it ends with.

    :return: the hash of parameters and optimizer state, and the copies in use per layer group
    """
    from sb3_mapd import MultiAgentPPO, make_vec_env
    from sb3_mapd.envs.scenarios import parse_scenario
    from sb3_mapd.experiments.specs import build_config, parse_method

    algo, overrides = parse_method("fps" if spec == COLORS else spec)
    config = build_config(algo, overrides, scenario, timesteps)
    env = make_vec_env(scenario, n_envs=config.n_envs, seed=seed, **config.env_kwargs)
    model_kwargs = dict(config.model_kwargs)
    if spec == COLORS:
        first_of_color = parse_scenario(scenario).color_assignment  # [N]
        model_kwargs["sharing"] = {"shallow": first_of_color, "deep": first_of_color}
    model = MultiAgentPPO(config.policy, env, seed=seed, verbose=0, **model_kwargs)
    model.learn(config.n_timesteps, callback=config.callbacks)
    digest = hashlib.sha256()
    for name, value in sorted(model.policy.state_dict().items()):
        digest.update(name.encode())
        digest.update(value.detach().contiguous().numpy().tobytes())
    optimizer_state = model.policy.optimizer.state_dict()
    try:  # stored copies: the moments laid out over every copy, as the code before them kept them
        from sb3_mapd.policies.storage import every_copy_optimizer_state

        optimizer_state = every_copy_optimizer_state(model.policy.optimizer, [g.storage for g in model.policy.groups.values()])
    except ImportError:
        pass
    for _, state in sorted(optimizer_state["state"].items()):
        for _, value in sorted(state.items()):
            digest.update(value.detach().contiguous().numpy().tobytes())
    sharing = model.policy.sharing
    return {"hash": digest.hexdigest(), "assignment": {g: a.tolist() for g, a in sharing.as_dict().items()}}


#: key of the file's record of the machine (files written before it have none)
MACHINE = "machine"


def _machine_description() -> dict[str, str]:
    """``sb3_mapd.experiments.machine.machine_description`` of this checkout, loaded by path: the package on the
    path may be an older checkout without it."""
    import importlib.util

    source = Path(__file__).resolve().parents[1] / "sb3_mapd" / "experiments" / "machine.py"
    spec = importlib.util.spec_from_file_location("_machine", source)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.machine_description()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="JSON file of the fingerprints")
    parser.add_argument("--against", default=None, help="fingerprints of another checkout to compare with")
    args = parser.parse_args()
    th.set_num_threads(1)
    here = _machine_description()
    other = None if args.against is None else json.loads(Path(args.against).read_text())
    if other is not None and MACHINE in other and other[MACHINE] != here:
        print(f"{args.against} was made on {other[MACHINE]}, this machine is {here}:")
        print("its fingerprints say nothing about the code; make both files on one machine")
        return 2
    if other is not None and MACHINE not in other:
        print(f"{args.against} does not record its machine (the files written before the record were made on an Intel")
        print(f"Xeon): if it was made on another CPU model than {here['cpu']!r}, a difference says nothing about the code")
    prints: dict[str, Any] = {}
    for scenario, timesteps in SCENARIOS:
        for spec in METHODS:
            prints[f"{scenario} {spec}"] = fingerprint(scenario, spec, timesteps)
            print(f"{scenario} {spec}: {prints[f'{scenario} {spec}']['hash'][:16]}", flush=True)
    Path(args.out).write_text(json.dumps({MACHINE: here, **prints}, indent=1))
    if other is None:
        return 0
    other = {key: value for key, value in other.items() if key != MACHINE}
    former = not any(spec in key for key in other for spec in FORMER_NAMES)  # written before the config's start changed
    counterpart = {}
    for key in prints:
        scenario, spec = key.split(" ", 1)
        if former and spec in FORMER_NAMES:
            counterpart[key] = f"{scenario} {FORMER_NAMES[spec]}"
        elif not (former and spec in FORMER_NAMES.values()):
            counterpart[key] = key
    differ = sorted(key for key, old in counterpart.items() if other.get(old, {}).get("hash") != prints[key]["hash"])
    new = sorted(set(prints) - set(counterpart))
    suffix = f"; differ: {', '.join(differ)}" if differ else ""
    suffix += f"; without a counterpart there: {', '.join(new)}" if new else ""
    print(f"{len(counterpart) - len(differ)} of {len(counterpart)} fingerprints equal{suffix}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
