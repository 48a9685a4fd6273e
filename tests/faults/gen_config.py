"""Values and configuration: booleans are not numbers, NaN and inf are refused, cycles and duplicates are errors.

Every case is a configuration pocli must refuse with exit 2 and a one-line
message (``error``): network ``[audit]`` tolerances, ``[signals]`` scales,
derived-signal cycles and a signal shadowing a column, a PC block's ``beta``, a
block's ``initial_energy_J`` and ``storage``,
``--tol-*`` options, budgets, variants (file and ``--variant``), and audit JSON
read back by the gate (null, string, missing, non-finite figures, unknown
``schema_version``). One case checks that when both sidecars exist, the one
used is named.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from . import base
from .cases import Case
from .common import FAST, audit
from .gen_outputs import BUDGET, _audit_json

KLASS = "config"
RULE = '[[block]]\nname = "damper"\ngenerated_max_J = 1.0\n'
BAD_NUMBERS = {"true": "true", "nan": "nan", "inf": "inf", "big": "1e999", "neg-inf": "-inf"}


def _csv_with_network(text: str) -> dict[str, bytes]:
    return {"run.csv": base.csv_text().encode(), "run.pocli.toml": text.encode()}


def _network_cases() -> list[Case]:
    out = []
    seed = 7000
    for key in ("tol_abs_J", "tol_rel", "tol_residual_rel"):
        for tag, value in BAD_NUMBERS.items():
            text = base.network_toml("fa", "fb", "v", extra=f"[audit]\n{key} = {value}\n\n")
            out.append(
                audit(
                    f"config-audit-{key}-{tag}",
                    KLASS,
                    seed,
                    _csv_with_network(text),
                    "error",
                    "csv",
                    fast=key == "tol_abs_J" and tag in ("true", "nan"),
                )
            )
    for tag, value in BAD_NUMBERS.items():
        text = base.network_toml("fa2", "fb", "v", extra=f'[signals.fa2]\nfrom = "fa"\nscale = {value}\n\n')
        out.append(
            audit(
                f"config-signal-scale-{tag}", KLASS, seed, _csv_with_network(text), "error", "csv", fast=tag == "true"
            )
        )
    cycles = {
        "self": '[signals.a]\nfrom = "a"\n\n',
        "pair": '[signals.a]\nfrom = "b"\n[signals.b]\nfrom = "a"\n\n',
        "triple": '[signals.a]\nfrom = "b"\n[signals.b]\nfrom = "c"\n[signals.c]\nfrom = "a"\n\n',
        "velocity-self": '[signals.a]\nderive = "velocity"\nfrom = "a"\n\n',
        "stack-self": '[signals.a]\ncolumns = ["a", "fa"]\n\n',
    }
    for tag, extra in cycles.items():
        text = base.network_toml("a", "fb", "v", extra=extra)
        out.append(
            audit(
                f"config-derived-cycle-{tag}",
                KLASS,
                seed,
                _csv_with_network(text),
                "error",
                "csv",
                fast=tag == "pair",
                timeout_s=30,
            )
        )
    text = base.network_toml("fa", "fb", "v", extra='[signals.v]\nfrom = "fa"\nscale = 2.0\n\n')
    out.append(audit("config-signal-shadows-column", KLASS, seed, _csv_with_network(text), "error", "csv", fast=True))
    for tag, value in BAD_NUMBERS.items():
        pc = (
            f'\n[[block]]\nname = "pc"\nkind = "passivity_controller"\ncontrols = ["pump"]\nbeta = {value}\n'
            '[[block.port]]\nforce = "fa"\nvelocity = "v"\ndirection = "into"\n'
        )
        text = base.network_toml("fa", "fb", "v") + pc
        out.append(audit(f"config-pc-beta-{tag}", KLASS, seed, _csv_with_network(text), "error", "csv", fast=False))
    for tag, value in {**BAD_NUMBERS, "negative": "-1.0"}.items():
        text = base.network_toml("fa", "fb", "v").replace(
            'name = "pump"\n', f'name = "pump"\ninitial_energy_J = {value}\n'
        )
        out.append(
            audit(
                f"config-initial-energy-{tag}", KLASS, seed, _csv_with_network(text), "error", "csv", fast=tag == "nan"
            )
        )
    for tag, storage in {"empty": '""', "number": "3", "missing-urdf": '{ urdf = "nowhere.urdf" }'}.items():
        text = base.network_toml("fa", "fb", "v").replace('name = "pump"\n', f'name = "pump"\nstorage = {storage}\n')
        out.append(audit(f"config-storage-{tag}", KLASS, seed, _csv_with_network(text), "error", "csv", fast=False))
    return out


def _option_cases() -> list[Case]:
    out = []
    for opt in ("--tol-abs", "--tol-rel"):
        for value in ("nan", "inf", "NaN", "infinity"):
            out.append(
                audit(
                    f"config-option{opt}-{value}",
                    KLASS,
                    7100,
                    dict(base.clean("csv")),
                    "error",
                    "csv",
                    extra=(opt, value),
                    fast=value == "nan" and opt == "--tol-abs",
                )
            )
    return out


def _replay_cases() -> list[Case]:
    out = []
    rep = ("replay", "run.csv", "--block", "damper", "--json", "out/result.json", "-q")
    specs = {
        "variant-beta-nan": "series:beta=nan",
        "variant-beta-inf": "series:beta=inf",
        "variant-fmax-nan": "series:f_max=nan",
        "variant-vmin-true": "series:v_min=true",
        "variant-duplicate-beta": "series:beta=1,beta=2",
        "variant-duplicate-name": "series:name=a,name=b",
    }
    for tag, spec in specs.items():
        out.append(
            Case(
                f"config-{tag}",
                KLASS,
                7200,
                dict(base.clean("csv")),
                (*rep, "--variant", spec),
                "error",
                tags=FAST if tag == "variant-duplicate-beta" else frozenset(),
            )
        )
    for key in ("beta", "f_max", "alpha_max"):
        for tag, value in BAD_NUMBERS.items():
            if tag == "neg-inf":
                continue
            text = f'[[variant]]\ncausality = "series"\n{key} = {value}\nname = "v"\n'
            files = {**base.clean("csv"), "v.toml": text.encode()}
            out.append(
                Case(
                    f"config-variants-{key}-{tag}",
                    KLASS,
                    7200,
                    files,
                    (*rep, "--variants", "v.toml"),
                    "error",
                    tags=frozenset(),
                )
            )
    return out


def _budget_cases() -> list[Case]:
    out = []
    gate = ("gate", "run.csv", "--budget", "budget.toml", "-q")
    rules = {
        **{
            f"generated_max_J-{t}": f'[[block]]\nname = "damper"\ngenerated_max_J = {v}\n'
            for t, v in BAD_NUMBERS.items()
        },
        "energy_min_J-nan": '[[block]]\nname = "damper"\nenergy_min_J = nan\n',
        "active_fraction-true": '[[block]]\nname = "damper"\nactive_fraction = true\n',
        "run-residual-nan": '[run]\ntellegen_residual_rel = nan\n[[block]]\nname = "damper"\ngenerated_max_J = 1.0\n',
        "baseline-tolerance-nan": RULE + "[baseline]\ntolerance_rel = nan\n",
        "baseline-tolerance-true": RULE + "[baseline]\ntolerance_rel = true\n",
    }
    for tag, text in rules.items():
        files = {**base.clean("csv"), "budget.toml": text.encode()}
        out.append(
            Case(
                f"config-budget-{tag}",
                KLASS,
                7300,
                files,
                gate,
                "error",
                result=None,
                exit_ok=(0, 1),
                tags=FAST if tag == "generated_max_J-nan" else frozenset(),
            )
        )
    return out


def _gate_json_cases() -> list[Case]:
    doc = json.loads(_audit_json())
    out = []

    def damper(d: dict[str, Any]) -> dict[str, Any]:
        return next(b for b in d["blocks"] if b["name"] == "damper")

    def edit(fn: Any) -> bytes:
        d = json.loads(json.dumps(doc))
        fn(d)
        return json.dumps(d).encode()

    lies = {
        "figure-null": edit(lambda d: damper(d).__setitem__("generated_max_J", None)),
        "figure-string": edit(lambda d: damper(d).__setitem__("generated_max_J", "0.01")),
        "figure-missing": edit(lambda d: damper(d).pop("generated_max_J")),
        "figure-nan": edit(lambda d: damper(d).__setitem__("generated_max_J", float("nan"))),
        "figure-inf": edit(lambda d: damper(d).__setitem__("generated_max_J", float("-inf"))),
        "figure-bool": edit(lambda d: damper(d).__setitem__("generated_max_J", False)),
        "schema-unknown": edit(lambda d: d.__setitem__("schema_version", 99)),
        "schema-missing": edit(lambda d: d.pop("schema_version")),
        "blocks-not-list": edit(lambda d: d.__setitem__("blocks", {"damper": 1})),
        "verdict-null": edit(lambda d: damper(d).__setitem__("verdict", None)),
    }
    for tag, data in lies.items():
        files = {"run.audit.json": data, "budget.toml": BUDGET}
        out.append(
            Case(
                f"config-gate-json-{tag}",
                KLASS,
                7400,
                files,
                ("gate", "run.audit.json", "--budget", "budget.toml", "-q"),
                # a block's verdict is no figure a budget uses: the gate may ignore it (docs/reliability.md)
                "any" if tag == "verdict-null" else "error",
                result=None,
                exit_ok=(0, 1),
                tags=FAST if tag in ("figure-null", "schema-unknown") else frozenset(),
            )
        )
    return out


def _check_both_sidecars(workdir: Path, doc: Any) -> str | None:
    text = json.dumps(doc)
    if not str(doc.get("network_source", "")).endswith("run.csv.pocli.toml"):
        return f"network_source is {doc.get('network_source')!r}, not the full-name sidecar run.csv.pocli.toml"
    if '"run.pocli.toml' not in text and "/run.pocli.toml" not in text:
        return "the JSON does not say that run.pocli.toml was also there and not used"
    return None


def cases() -> list[Case]:
    both = {**base.clean("csv"), "run.csv.pocli.toml": base.CSV_NETWORK.encode()}
    extra = [audit("config-both-sidecars", KLASS, 7500, both, "same", "csv", fast=True, check=_check_both_sidecars)]
    return _network_cases() + _option_cases() + _replay_cases() + _budget_cases() + _gate_json_cases() + extra
