"""1D error budget: paper checkpoint, analytic limits, reference stability rule, exact discrete loop, CLI."""
from __future__ import annotations

import contextlib
import io
import json
import math

import numpy as np
import pytest

from wavedriver_control.model import budget as b
from wavedriver_sim.cli.main import main as cli_main
from wavedriver_sim.errors import InputError
from wavedriver_sim.physics.conventions import BAND_MIN_HZ

pytestmark = pytest.mark.unit

PAPER = b.BudgetParams()


def reference_grid(params: b.BudgetParams) -> np.ndarray:
    """Independent pair-by-pair reading of the reference rule, +f and -f branches evaluated separately.

    Returns the (gain x leak) WFE grid with NaN for excluded pairs.
    """
    f = np.logspace(np.log10(BAND_MIN_HZ), np.log10(1 / params.ts / 2), 1000)
    low = f <= 5
    shape = (f**2 + params.f0**2) ** params.alpha
    psd = shape * params.wfe_in_pm**2 / np.trapezoid(shape[low], x=f[low])
    psd = psd + 0.25 / params.beta**2 * 8 * 10 ** ((params.mv + 3) / 2.5)

    def hol(freq, g, lk):
        s = 2j * np.pi * freq
        zoh = (1 - np.exp(-params.ts * s)) / (params.ts * s)
        return zoh * np.exp(-params.tau * s) * g / (1 - lk * np.exp(-params.ts * s)) * zoh

    def margins(h):
        x = np.sign(np.abs(h) ** 2 - 1)
        idx = [i for i in range(len(h) - 1) if x[i] != x[i + 1]]
        pm = 180.0 if not idx else min(180 - abs(math.degrees(np.angle(h[i]))) for i in idx)
        y = np.sign(h.imag)
        idx = [i for i in range(len(h) - 1) if y[i] != y[i + 1]]
        cross = min(h.real[i] for i in idx) if idx else h.real[-1]
        return pm, cross

    out = np.full((20, 20), np.nan)
    for i, g in enumerate(np.linspace(0.01, 2, 20)):
        for j, lk in enumerate(np.flip(1 - np.logspace(np.log10(1e-5), np.log10(0.99), 20))):
            (pmp, gp), (pmn, gn) = margins(hol(f, g, lk)), margins(hol(-f, g, lk))
            pm, gm = np.round(min(pmp, pmn), 1), np.round(min(gp, gn), 1)
            with np.errstate(divide="ignore"):
                if pm <= 45 or -1 / gm <= 2.5:
                    continue
            out[i, j] = np.sqrt(np.trapezoid(np.abs(1 / (1 + hol(f, g, lk))) ** 2 * psd, x=f))
    return out


def test_paper_checkpoint_64_pm():
    r = b.optimize(PAPER)
    assert round(r.output_wfe_pm) == 64
    assert r.stable_pairs > 0 and r.phase_margin_deg > 45 and r.gain_margin > 2.5
    assert r.gain in b.GAINS and r.leak in b.LEAKS


@pytest.mark.parametrize("params", [PAPER, b.BudgetParams(ts=0.01, tau=3e-3, f0=1.0, mv=2.0, beta=0.3),
                                    b.BudgetParams(ts=2e-3, tau=0.0, f0=0.1, alpha=-1.5, wfe_in_pm=300.0)])
def test_vectorised_grid_matches_pair_by_pair_reference_reading(params):
    ref = reference_grid(params)
    r = b.optimize(params)
    np.testing.assert_array_equal(np.isnan(r.wfe_grid_pm), np.isnan(ref))
    np.testing.assert_allclose(r.wfe_grid_pm, ref, rtol=1e-9)
    assert r.output_wfe_pm == pytest.approx(np.nanmin(ref), rel=1e-12)


def test_psd_normalisation_and_noise_level():
    f = b.frequencies(0.01)
    assert f[0] == pytest.approx(BAND_MIN_HZ) and f[-1] == pytest.approx(50.0) and f.size == 1000
    p = b.input_psd(f, 100.0, 2.0, -2.0)
    low = f <= 5
    assert np.trapezoid(p[low], x=f[low]) == pytest.approx(100.0**2)
    # local log-log slope of (f^2 + f0^2)^alpha is 2 alpha f^2 / (f^2 + f0^2) (-> 2 alpha)
    slope = np.log(p[-1] / p[-2]) / np.log(f[-1] / f[-2])
    assert slope == pytest.approx(-4.0 * f[-1] ** 2 / (f[-1] ** 2 + 4.0), rel=1e-4)
    # mV = -3, beta = 0.5: 0.25 / 0.25 * 8 * 10^0 = 8 pm^2/Hz; 1 mag fainter is 10^0.4 more
    assert b.noise_psd(f, -3.0, 0.5) == pytest.approx(np.full(1000, 8.0))
    assert b.noise_psd(f[:1], -2.0, 0.5)[0] == pytest.approx(8.0 * 10**0.4)


def test_zero_gain_gives_unit_rejection_and_open_loop_output():
    f = b.frequencies(PAPER.ts)
    assert np.abs(b.rejection_tf(f, 0.1, 1.5e-3, 1e-12, 0.5)) == pytest.approx(np.ones_like(f))
    assert b.output_wfe_pm(PAPER, 1e-12, 0.5) == pytest.approx(b.open_loop_wfe_pm(PAPER), rel=1e-9)
    # the open-loop integral itself: 8 pm^2/Hz noise plus the input, 100 pm over the points f <= 5 Hz.
    # At Ts = 0.1 s the last grid point is 5.000000000000001 Hz (logspace rounding), so as in the
    # reference code the last interval is outside the normalisation and adds to the 100 pm.
    f = b.frequencies(0.1)
    assert f[-1] > 5.0 and f[-2] < 5.0
    p = b.input_psd(f, 100.0, 2.0, -2.0)
    last = (p[-1] + p[-2]) / 2 * (f[-1] - f[-2])
    noise_var = 8.0 * (f[-1] - f[0])
    assert b.open_loop_wfe_pm(PAPER) == pytest.approx(math.sqrt(100.0**2 + last + noise_var), rel=1e-9)


def test_bright_source_faster_loop_lowers_output():
    wfe = [b.optimize(PAPER.replace(ts=ts, mv=-15.0, tau=0.0)).output_wfe_pm for ts in (0.03, 0.01, 3e-3, 1e-3)]
    assert all(a > c for a, c in zip(wfe, wfe[1:]))
    assert wfe[-1] < 2.0


def test_minimum_loop_rate_for_10_pm_near_paper_137_hz():
    """Paper appendix: adjusting Ts and mV (others at defaults) a 137 Hz loop is needed for 10 pm."""
    rates = np.arange(120.0, 150.0, 0.5)

    ok = [r for r in rates if b.optimize(PAPER.replace(ts=1 / r, mv=-15.0)).output_wfe_pm <= 10.0]
    assert ok and 130.0 <= ok[0] <= 137.0                      # ours: 132.5 Hz in the bright limit
    # the paper's default mV = -3 is noise-limited: far above 10 pm at these rates
    assert all(b.optimize(PAPER.replace(ts=1 / r)).output_wfe_pm > 20.0 for r in (137.0, 300.0))


def test_pure_integrator_no_delay_reads_crossing_next_to_nyquist():
    # H_ol(Nyquist) = (2 / (i pi))^2 g / (1 + l) = -2 g / pi^2 for l = 1; the curve meets the real
    # axis only there, so the reading is Re H_ol at the grid point just below (or at) Nyquist
    ev = b.evaluate_grid(PAPER.replace(tau=0.0), gains=np.array([0.5, 1.0]), leaks=np.array([1.0]))
    nyq = np.array([-1 / np.pi**2, -2 / np.pi**2])
    assert np.all(ev.real_crossing[:, 0] <= nyq * (1 - 1e-12))
    np.testing.assert_allclose(ev.real_crossing[:, 0], nyq, rtol=0.03)


def test_discrete_loop_poles_and_margins_against_independent_algebra():
    ts, tau = 0.1, 1.5e-3
    r = tau / ts
    for g, lk in [(0.3, 0.99), (1.16, 0.46), (0.65, 0.58), (1.9, 0.999)]:
        s = b.discrete_stability(ts, tau, g, lk)
        # L = g / (1 - l/z) ((1-r)/z + r/z^2) = g ((1-r) z + r) / ((z - l) z); poles of 1/(1 + L)
        char = np.polyadd(np.polymul([1, -lk], [1, 0]), [g * (1 - r), g * r])
        assert s.max_pole_radius == pytest.approx(np.max(np.abs(np.roots(char))), rel=1e-9)
        # scaling the gain by the gain margin puts a closed-loop pole on the unit circle
        gg = g * s.gain_margin
        char = np.polyadd(np.polymul([1, -lk], [1, 0]), [gg * (1 - r), gg * r])
        assert np.max(np.abs(np.roots(char))) == pytest.approx(1.0, abs=1e-6)
    # pure integrator, no delay: exact GM = 2 / g (the grid reading says pi^2 / (2 g))
    assert b.discrete_stability(0.1, 0.0, 0.5, 1.0).gain_margin == pytest.approx(4.0)


def test_grid_and_exact_stability_classification_on_a_few_pairs():
    ev = b.evaluate_grid(PAPER, gains=np.array([0.2, 1.16, 1.9]), leaks=np.array([0.46]))
    exact = [b.discrete_stability(0.1, 1.5e-3, g, 0.46).stable for g in (0.2, 1.16, 1.9)]
    assert list(ev.stable[:, 0]) == [True, True, False]
    assert exact == [True, False, False]        # grid rule is lenient at g = 1.16 (exact GM 1.29)


def test_refine_is_exactly_stable_and_not_worse_than_the_best_exactly_stable_grid_pair():
    gains, leaks = b.GAINS[::3], b.LEAKS[::3]                  # 7 x 7 subset of the grid: fast
    r = b.optimize(PAPER, "refine", gains=gains, leaks=leaks)
    assert r.optimizer == "refine" and r.stable
    assert b.discrete_stability(PAPER.ts, PAPER.tau, r.gain, r.leak).stable
    info = r.refine
    assert r.output_wfe_pm <= info["best_discrete_grid_wfe_pm"] + 1e-9
    assert info["improvement_pm"] == pytest.approx(info["grid_output_wfe_pm"] - r.output_wfe_pm)
    d = info["stability_disagreement"]
    grid = b.optimize(PAPER, gains=gains, leaks=leaks)
    assert sum(d.values()) == 49 and d["stable_both"] + d["grid_stable_discrete_unstable"] == grid.stable_pairs
    assert d["grid_stable_discrete_unstable"] > 0                # the grid rule is lenient at high gain
    json.dumps(r.to_json_dict(), allow_nan=False)


@pytest.mark.parametrize("field,value", [("ts", 0.0), ("ts", -1.0), ("tau", -1e-3), ("beta", 0.0), ("beta", 1.5),
                                         ("wfe_in_pm", 0.0), ("f0", -0.1), ("alpha", 0.0), ("mv", math.nan)])
def test_bad_input_names_the_parameter(field, value):
    with pytest.raises(InputError, match=field):
        PAPER.replace(**{field: value})


def test_no_stable_controller_is_reported_not_nan():
    # the reference grid always keeps g = 0.01 (|H_ol| << 1); an all-high-gain grid is all unstable
    r = b.optimize(PAPER.replace(ts=1e-3, tau=0.02), gains=np.array([1.5, 2.0]))
    assert r.stable_pairs == 0 and not r.stable and "no stable controller" in r.message
    d = r.to_json_dict()
    assert d["output_wfe_pm"] is None and d["gain"] is None
    json.dumps(d, allow_nan=False)


def _run_cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli_main(argv)
    return code, out.getvalue(), err.getvalue()


def test_cli_json_schema():
    code, out, _ = _run_cli(["budget", "--json"])
    assert code == 0
    d = json.loads(out)
    for key in ("output_wfe_pm", "gain", "leak", "bandwidth_hz", "gain_margin", "phase_margin_deg",
                "stable_pairs", "optimizer"):
        assert key in d
    assert round(d["output_wfe_pm"]) == 64 and d["optimizer"] == "grid" and isinstance(d["stable_pairs"], int)


def test_cli_bad_input_and_no_controller_exit_codes(tmp_path):
    code, _, err = _run_cli(["budget", "--beta", "2"])
    assert code == 2 and "beta" in err
    png = tmp_path / "b.png"
    code, _, _ = _run_cli(["budget", "--plot", str(png)])
    assert code == 0 and png.stat().st_size > 10_000
