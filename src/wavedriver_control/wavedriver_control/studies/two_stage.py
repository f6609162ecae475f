"""``python -m wavedriver_control.studies.two_stage [--json]``: the joint tuning of the M1 + HBDM pair per
architecture, from the two-rate model (:func:`wavedriver_control.model.two_stage.tune`, about a minute)."""
from __future__ import annotations

from wavedriver_control.model.two_stage import tune


def main(argv=None) -> int:
    import argparse
    import json
    import sys

    parser = argparse.ArgumentParser(prog="python -m wavedriver_control.studies.two_stage",
                                     description="joint tuning of the M1 + HBDM pair per architecture (model)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args(argv)
    doc = tune()
    if args.json:
        print(json.dumps(doc, indent=2, default=float))
        return 0
    for name, r in doc["architectures"].items():
        g = r["gains"]
        print(f"{name:16s} residual {r['residual_pm']:6.2f} pm  HBDM stroke {r['hbdm_stroke_pm']:6.1f} pm  "
              f"M1 stroke {r['m1_stroke_pm']:5.1f} pm  HBDM g {g['hbdm_gain']:.4f} l {g['hbdm_leak']:.4f}  "
              f"M1 g {g['m1_gain']:.3f} l {g['m1_leak']:.3f}", file=sys.stdout)
        for s in r.get("scan", []):
            g = s["gains"]
            print(f"{'':18s}M1 g {g['m1_gain']:.3f}: residual {s['residual_pm']:6.2f} pm, HBDM stroke "
                  f"{s['hbdm_stroke_pm']:6.1f} pm (HBDM re-tuned g {g['hbdm_gain']:.4f} l {g['hbdm_leak']:.4f})")
    return 0



if __name__ == "__main__":
    raise SystemExit(main())
