"""FPGA resource/latency predictions of a dense ReLU network by rule4ml (optional extra ``fpga``).

rule4ml (IMPETUS, Universite de Sherbrooke; GPL-3.0) ships neural networks trained on hls4ml +
Vivado HLS syntheses of many small models; it *predicts* a synthesis report, it does not synthesise.
The paper's section "FPGAs" used it for its 111-111-111-1 network at ap_fixed<16,6>, reuse factor 1,
on an AMD Alveo U200 (rule4ml's board "alveo-u200", part xcu200-fsgd2104-2-e).

rule4ml 0.2.0 carries three predictor families inside its wheel (no download at run time):

* ``v1-mlp``: the MLPs of rule4ml 0.1.x (same weight files), boards pynq-z2 / zcu102 / alveo-u200;
* ``v2-mlp``: retrained MLPs, also alveo-u250, and an INTERVAL (initiation interval) output;
* ``v2-gnn``: graph networks over the layer sequence (the default of ``MultiModelWrapper``), which
  also take the hls4ml version (0.8.1, 1.1.0) and the Vivado version (2019.1 ... 2024.2).

:func:`predict` builds the network as a Keras model (rule4ml parses Keras, torch or ONNX models),
runs the chosen families and returns plain dicts.  rule4ml and its stack (TensorFlow, Keras, torch,
torch-geometric, pandas, ...) are imported only when :func:`predict` runs; without them it raises
:class:`Rule4mlUnavailable` naming the optional extra ``fpga`` (``tools/install_fpga.sh``).

Percentages are of rule4ml's own board totals (``supported_boards.json``); for the U200 these count
BRAM in 18 kb halves (4320), so "BRAM %" is of the 2160 BRAM36 of the paper's table as well.

The paper's cycles, DSP and LUT shares are those of the v1 MLP (rule4ml 0.1.x's predictor, the one of the
paper's time) for four dense layers of 111 on 111 inputs, Latency strategy; its BRAM share is not the paper's.
The predictions of every family for both readings of the network are in docs/conventions.md (FPGA).  Numbers
are the same run after run and offline (the weights ship in the wheel).  A v2-gnn prediction changes with the
other models passed in the same rule4ml call (sequences padded to the longest) and with a Sequential model, so
:func:`predict` passes one functional model per call.
"""
from __future__ import annotations

import importlib.util
import json
import os
import time
from pathlib import Path
from typing import Any

FAMILIES = ("v1-mlp", "v2-mlp", "v2-gnn")
TARGETS = ("BRAM", "DSP", "FF", "LUT", "CYCLES", "INTERVAL")
EXTRA = "fpga"
# The paper's network and settings (section "FPGAs"): "111 nodes in each layer", scaled down from "256 input
# nodes, two hidden 256 node hidden layers, and an output layer with one node", ReLU after every layer.
# Read as node counts [input, hidden, hidden, output] that is 111-111-111-1 (three dense layers, what
# fpga.PAPER_111 assumes); read as Keras layers (a Dense(111) "input layer" on 111 inputs, two hidden
# Dense(111), Dense(1)) it is 111-111-111-111-1 (four dense layers).  rule4ml's v1 MLP reproduces the
# paper's cycles, DSP and LUT for the second reading (module docstring, Results).
PAPER_LAYERS = (111, 111, 111, 1)
PAPER_LAYERS_KERAS = (111, 111, 111, 111, 1)
PAPER_REUSE_FACTOR = 1  # "utilizing each DSP only once (minimal reuse of resources)"
PAPER_SETTINGS: dict[str, str] = {"precision": "ap_fixed<16,6>", "board": "alveo-u200"}
PAPER_VALUES = {"cycles": 266.48, "bram_pct": 2.01, "dsp_pct": 3.39, "lut_pct": 46.46}


class Rule4mlUnavailable(ImportError):
    """rule4ml (the optional extra ``fpga``) is not installed in this environment."""


def available() -> bool:
    """True when rule4ml can be imported (checked without importing it or TensorFlow)."""
    return importlib.util.find_spec("rule4ml") is not None


def _import_rule4ml():
    """rule4ml's wrappers module (this imports TensorFlow, Keras and torch: several seconds)."""
    if not available():
        raise Rule4mlUnavailable(
            f"rule4ml is not installed: it is the optional extra '{EXTRA}' "
            f"(tools/install_fpga.sh, or pip install 'wavedriver_control[{EXTRA}]' with torch==2.13.0 first)")
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    os.environ.setdefault("KERAS_BACKEND", "tensorflow")
    try:
        from rule4ml.models import wrappers
    except ImportError as exc:  # rule4ml present, one of its heavy dependencies missing or broken
        raise Rule4mlUnavailable(f"rule4ml is installed but cannot be imported ({exc}); "
                                 f"reinstall the optional extra '{EXTRA}'") from exc
    return wrappers


def _keras_model(layers, activation: str, output_activation: str | None, name: str):
    keras = _import_rule4ml().keras  # rule4ml's own Keras (a hard dependency of rule4ml)
    layers = [int(n) for n in layers]
    if len(layers) < 2 or min(layers) < 1:
        raise ValueError(f"layers must be >= 2 positive sizes [n_input, ..., n_output], got {layers}")
    inputs = keras.Input(shape=(layers[0],))
    x = inputs
    for i, n in enumerate(layers[1:]):
        last = i == len(layers) - 2
        act = (output_activation or "linear") if last else activation
        x = keras.layers.Dense(n, activation=act)(x)
    model = keras.Model(inputs=inputs, outputs=x, name=name)
    model.build((None, layers[0]))
    return model


def _load_family(wrappers, family: str):
    """A MultiModelWrapper holding every target of one predictor family shipped in the wheel."""
    version, kind = family.split("-")
    base = Path(wrappers.__file__).parent / "weights" / version / kind
    multi = wrappers.MultiModelWrapper()
    for target in TARGETS:
        config_path = base / f"{target}.config.json"
        if not config_path.exists():
            continue
        model_class = json.loads(config_path.read_text())["model_class"]
        torch_model = model_class.startswith("Torch")
        wrapper = wrappers.TorchModelWrapper() if torch_model else wrappers.KerasModelWrapper()
        wrapper.load(str(config_path), str(base / f"{target}.weights.{'pt' if torch_model else 'h5'}"))
        multi.add_model_wrapper(wrapper)
    return multi


def supported(family: str) -> dict[str, list]:
    """Boards, strategies, hls4ml and Vivado versions one family was trained on (from its config)."""
    if family not in FAMILIES:
        raise ValueError(f"family must be one of {FAMILIES}, got {family!r}")
    wrappers = _import_rule4ml()
    version, kind = family.split("-")
    config = json.loads((Path(wrappers.__file__).parent / "weights" / version / kind / "CYCLES.config.json")
                        .read_text())
    maps = config["global_categorical_maps"]
    return {key: list(maps.get(key, {})) for key in ("board", "strategy", "hls4ml_version", "vivado_version")}


def predict(layers=PAPER_LAYERS, *, precision: str = "ap_fixed<16,6>", board: str = "alveo-u200",
            strategy: str = "latency", reuse_factor: int = 1, families=FAMILIES,
            activation: str = "relu", output_activation: str | None = "relu",
            hls4ml_version: str | None = "1.1.0", vivado_version: str | None = "2023.2") -> list[dict[str, Any]]:
    """rule4ml's predictions for a dense network ``layers`` = [n_input, hidden..., n_output].

    One dict per family: ``family``, the settings, ``cycles``, ``interval`` (v2 only), and for each
    resource its count and percentage of the board (``bram``, ``bram_pct``, ``dsp``, ``dsp_pct``, ``ff``,
    ``ff_pct``, ``lut``, ``lut_pct``), plus ``seconds`` (that family's load + prediction time).
    ``hls4ml_version`` / ``vivado_version`` apply to ``v2-gnn`` only (the MLPs take neither).
    Raises :class:`Rule4mlUnavailable` without the extra, ValueError for settings a family was not
    trained on (rule4ml's own message).
    """
    families = list(families)
    bad = [f for f in families if f not in FAMILIES]
    if bad:
        raise ValueError(f"family must be one of {FAMILIES}, got {bad}")
    wrappers = _import_rule4ml()
    model = _keras_model(layers, activation, output_activation, "-".join(str(int(n)) for n in layers))
    results = []
    for family in families:
        t0 = time.perf_counter()
        multi = _load_family(wrappers, family)
        # a new config dict per call: rule4ml rewrites the configs it is given
        hls_config = {"board": board.lower(), "model": {"strategy": strategy.lower(), "precision": precision,
                                                       "reuse_factor": int(reuse_factor)}}
        kwargs: dict[str, Any] = {"hls_configs": [hls_config]}
        gnn = family == "v2-gnn"
        kwargs["hls4ml_versions"] = [hls4ml_version] if gnn and hls4ml_version else None
        kwargs["vivado_versions"] = [vivado_version] if gnn and vivado_version else None
        try:
            df = multi.predict([model], round_digits=6, **kwargs)
        except Exception as exc:  # rule4ml raises bare Exception for unsupported boards/strategies
            raise ValueError(f"rule4ml {family}: {exc}") from exc
        if len(df) != 1:
            raise RuntimeError(f"rule4ml {family}: expected one prediction row, got {len(df)}")
        row = df.iloc[0].to_dict()
        out: dict[str, Any] = {"family": family, "layers": [int(n) for n in layers], "board": board.lower(),
                               "strategy": strategy.lower(), "precision": precision,
                               "reuse_factor": int(reuse_factor),
                               "hls4ml_version": hls4ml_version if gnn else None,
                               "vivado_version": vivado_version if gnn else None}
        for key in ("BRAM", "DSP", "FF", "LUT"):
            out[key.lower()] = _num(row.get(key))
            out[f"{key.lower()}_pct"] = _num(row.get(f"{key} (%)"))
        out["cycles"] = _num(row.get("CYCLES"))
        out["interval"] = _num(row.get("INTERVAL"))
        out["seconds"] = time.perf_counter() - t0
        results.append(out)
    return results


def _num(value) -> float | None:
    if value is None:
        return None
    value = float(value)
    return None if value != value else value  # NaN (target absent in this family) -> None


def main(argv=None) -> int:
    """``python -m wavedriver_control.controllers.rule4ml_estimate``: the paper's network, every family."""
    import argparse

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--layers", action="append", help="comma-separated node counts, repeatable "
                   f"(default: {','.join(map(str, PAPER_LAYERS))} and {','.join(map(str, PAPER_LAYERS_KERAS))})")
    p.add_argument("--precision", default=PAPER_SETTINGS["precision"])
    p.add_argument("--board", default=PAPER_SETTINGS["board"])
    p.add_argument("--strategy", default="latency,resource", help="comma-separated")
    p.add_argument("--reuse-factor", type=int, default=PAPER_REUSE_FACTOR)
    p.add_argument("--output-activation", default="relu", help="'linear' for none")
    p.add_argument("--hls4ml-version", default="1.1.0")
    p.add_argument("--vivado-version", default="2023.2")
    p.add_argument("--families", default=",".join(FAMILIES))
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    nets = [[int(n) for n in text.split(",")] for text in (a.layers or [])] or [list(PAPER_LAYERS),
                                                                                 list(PAPER_LAYERS_KERAS)]
    rows = []
    for layers in nets:
        for strategy in a.strategy.split(","):
            rows += predict(layers, precision=a.precision, board=a.board, strategy=strategy,
                            reuse_factor=a.reuse_factor, families=a.families.split(","),
                            output_activation=None if a.output_activation == "linear" else a.output_activation,
                            hls4ml_version=a.hls4ml_version, vivado_version=a.vivado_version)
    if a.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{a.board}, {a.precision}, reuse factor {a.reuse_factor}, output activation {a.output_activation}; "
          f"v2-gnn at hls4ml {a.hls4ml_version}, Vivado {a.vivado_version}")
    head = f"{'network':18} {'family':7} {'strategy':8} {'cycles':>8} {'BRAM%':>7} {'DSP%':>7} {'FF%':>7} {'LUT%':>7}"
    print(head + f" {'s':>6}")
    for r in rows:
        print(f"{'-'.join(map(str, r['layers'])):18} {r['family']:7} {r['strategy']:8} " + " ".join(
            f"{r[k]:>7.2f}" if r[k] is not None else f"{'-':>7}"
            for k in ("cycles", "bram_pct", "dsp_pct", "ff_pct", "lut_pct")) + f" {r['seconds']:6.2f}")
    print(f"{'paper (rule4ml)':35} {PAPER_VALUES['cycles']:>8.2f} {PAPER_VALUES['bram_pct']:>7.2f} "
          f"{PAPER_VALUES['dsp_pct']:>7.2f} {'-':>7} {PAPER_VALUES['lut_pct']:>7.2f}")
    print(f"total {time.perf_counter() - t0:.2f} s (imports included)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
