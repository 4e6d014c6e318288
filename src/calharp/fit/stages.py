"""The stages of a fit: initial model, Levenberg-Marquardt over degrees, linear refinement.

Each stage takes the packed lines (`Packed`) and a model, and returns a better model and what it
did (one ``history`` entry per stage: ``{"stage", "degree", "n_params", "rms_px", "nfev"}``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..models import DistortionModel, DivisionModel, OpenCVModel, PolyModel, RadialModel
from ._lsq import Packed, lm, residual_jac, solve_normal, tls
from .options import FitOptions

__all__ = ["Stage", "centre_bounds", "initial_model", "linear_refine", "on_bound", "poly_ladder",
           "run_stages"]

_BROWN = ("k1", "k2", "k3", "p1", "p2")


def initial_model(options: FitOptions, image_size: Sequence[int]) -> DistortionModel:
    """The model a fit starts from: the identity of the family (or the given model)."""
    model = options.model
    if isinstance(model, DistortionModel):
        return model
    kind = str(model).lower()
    if kind == "poly":
        return PolyModel(image_size, 3, centre=options.centre, scale=options.scale)
    if kind == "radial":
        tang = (0.0, 0.0) if options.tangential else None
        return RadialModel(image_size, [0.0] * int(options.n_radial), centre=options.centre,
                           tangential=tang, scale=options.scale)
    if kind == "division":
        return DivisionModel(image_size, [0.0] * int(options.n_division), centre=options.centre,
                             scale=options.scale)
    return OpenCVModel(image_size, centre=options.centre, focal=options.focal)


def residuals(model: DistortionModel, pk: Packed) -> np.ndarray:
    """Signed distances of the corrected points to their lines' TLS lines."""
    _, _, r, _, _ = tls(model.undistort(pk.points), pk)
    return r


def _rms(r: np.ndarray) -> float:
    return float(np.sqrt(np.mean(r * r)))


@dataclass(frozen=True)
class Stage:
    """One degree of the polynomial ladder: the model after LM, its BIC and its Jacobian."""

    degree: int
    model: PolyModel
    dq: tuple[np.ndarray, np.ndarray]
    bic: float


def _poly_dq(model: PolyModel, pk: Packed) -> tuple[np.ndarray, np.ndarray]:
    return model.dundistort_dparams_xy(pk.points)


def _fit_poly_degree(model: PolyModel, pk: Packed, max_nfev: int | None):
    dq = _poly_dq(model, pk)
    p0 = pk.points

    def fun_jac(theta, want_jac):
        q = p0 + np.column_stack([dq[0] @ theta, dq[1] @ theta])
        return residual_jac(q, dq, pk, want_jac)

    theta, nfev = lm(fun_jac, model.params, max_nfev)
    return model.with_params(theta), dq, nfev


def poly_ladder(start: PolyModel, pk: Packed, degrees: Sequence[int], options: FitOptions,
                history: list[dict[str, Any]]) -> list[Stage]:
    """Levenberg-Marquardt at each degree of `degrees`, each started from the previous."""
    m = start
    out = []
    for d in degrees:
        m = m.with_degree(d) if d != m.degree else m
        m, dq, nfev = _fit_poly_degree(m, pk, options.max_nfev)
        r = residuals(m, pk)
        rss = float(r @ r)
        # Bayesian information criterion (the 2 nuisance parameters per line are the same at
        # every degree and cancel).
        bic = r.size * np.log(max(rss, 1e-300) / r.size) + m.n_params * np.log(r.size)
        out.append(Stage(d, m, dq, float(bic)))
        history.append({"stage": "lm", "degree": d, "n_params": m.n_params, "rms_px": _rms(r),
                        "nfev": nfev, "bic": float(bic)})
    return out


def linear_refine(model: PolyModel, dq: tuple[np.ndarray, np.ndarray], pk: Packed,
                  tol_px: float = 1e-3, max_rounds: int = 20) -> tuple[PolyModel, int]:
    """Fix normals, solve for coefficients (offsets eliminated), re-estimate normals; repeat.

    Stops when the RMS changes by less than `tol_px`, or when a round makes it worse (the
    previous solution is kept).
    """
    dqx, dqy = dq
    theta = model.params
    p0 = pk.points

    def corrected(th):
        return p0 + np.column_stack([dqx @ th, dqy @ th])

    n, _, r, _, _ = tls(corrected(theta), pk)
    rms = _rms(r)
    rounds = 0
    cnt = pk.counts[:, None]
    for rounds in range(1, max_rounds + 1):  # noqa: B007
        nl = n[pk.lid]
        # Offsets per line eliminated: centre the rows of each line.
        a = dqx * nl[:, 0, None]
        a += dqy * nl[:, 1, None]
        a -= (np.add.reduceat(a, pk.starts, axis=0) / cnt)[pk.lid]
        b = nl[:, 0] * p0[:, 0] + nl[:, 1] * p0[:, 1]
        b -= (np.bincount(pk.lid, b, pk.n_lines) / pk.counts)[pk.lid]
        if not pk.unit_weights:
            a *= pk.sqrt_w[:, None]
            b *= pk.sqrt_w
        new_theta = solve_normal(a, -b)
        n_new, _, r_new, _, _ = tls(corrected(new_theta), pk)
        new_rms = _rms(r_new)
        if new_rms > rms + 1e-9:
            break  # keep the better (LM) solution
        change = rms - new_rms
        theta, n, rms = new_theta, n_new, new_rms
        if change < tol_px:
            break
    return model.with_params(theta), rounds


def _spread_ratio(q: np.ndarray, spread_p: float) -> float:
    qc = q - q.mean(axis=0)
    return float(np.sqrt(np.sum(qc * qc) / spread_p))


def centre_bounds(model: DistortionModel, free_names: Sequence[str], margin: float | None
                  ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Bounds of the free parameters `free_names` for `lm`: the centre ``cx``, ``cy`` within
    the frame widened by `margin` times its width and height (`FitOptions.centre_margin`),
    the others free. (None, None) when nothing is bounded."""
    if margin is None or not {"cx", "cy"} & set(free_names):
        return None, None
    w, h = model.image_size
    box = {"cx": (-0.5 - margin * w, w - 0.5 + margin * w),
           "cy": (-0.5 - margin * h, h - 0.5 + margin * h)}
    lower = np.array([box.get(n, (-np.inf, np.inf))[0] for n in free_names])
    upper = np.array([box.get(n, (-np.inf, np.inf))[1] for n in free_names])
    return lower, upper


def on_bound(model: DistortionModel, margin: float | None) -> list[str]:
    """The centre coordinates of `model` that lie on the bound of `centre_bounds`."""
    names = [n for n in ("cx", "cy") if n in model.param_names]
    lower, upper = centre_bounds(model, names, margin)
    if lower is None or upper is None:
        return []
    values = [model.params[model.param_names.index(n)] for n in names]
    return [n for n, v, lo, hi in zip(names, values, lower, upper, strict=True)
            if v <= lo or v >= hi]


def fit_free(model: DistortionModel, pk: Packed, free_names: Sequence[str],
             max_nfev: int | None, scale_invariant: bool = False,
             centre_margin: float | None = None) -> tuple[DistortionModel, int]:
    """Levenberg-Marquardt on the parameters `free_names` of a model (analytic derivatives).

    With `scale_invariant`, the residuals are divided by rho = (spread of corrected points /
    spread of photo points), so that shrinking the corrected image gains nothing. With
    `centre_margin` (not None), the centre stays within the frame widened by that fraction of
    its size (`centre_bounds`).
    """
    names = model.param_names
    free = np.array([names.index(f) for f in free_names])
    base = model.params

    def full(theta):
        t = base.copy()
        t[free] = theta
        return t

    pc = pk.points - pk.points.mean(axis=0)
    spread_p = float(np.sum(pc * pc))
    # OpenCV's undistort is implicit (Newton): start each solve from the last accepted one
    implicit = isinstance(model, OpenCVModel)
    warm: dict[str, Any] = {"q": None, "theta": None, "q_theta": None, "lin": None}

    def undistort(m, theta, jac_too):
        if not implicit:
            if jac_too:
                q, dq = m.dundistort_dparams(pk.points, free)
                return q, (dq[:, 0, :].copy(), dq[:, 1, :].copy())
            return m.undistort(pk.points), None
        if warm["theta"] is not None and np.array_equal(theta, warm["theta"]):
            q = warm["q_theta"]  # LM asks for the Jacobian where it has just evaluated
        else:
            # Newton from the first-order prediction q + dq/dtheta (theta - theta0) at the last
            # point whose Jacobian is known (else from the last solution): it converges in one
            # or two steps where the map is invertible; 15 steps are plenty, and a trial step
            # that folds the map fails fast
            start = pk.points if warm["q"] is None else warm["q"]
            if warm["lin"] is not None:
                q0, th0, dqx0, dqy0 = warm["lin"]
                d = theta - th0
                start = q0 + np.column_stack([dqx0 @ d, dqy0 @ d])
            q = m.undistort(pk.points, start=start, max_iter=15)
            warm["theta"], warm["q_theta"] = theta.copy(), q
            if np.all(np.isfinite(q)):
                warm["q"] = q
        if not jac_too:
            return q, None
        dq = m.undistort_jac(q, free)
        if np.all(np.isfinite(q)):
            warm["lin"] = (q, theta.copy(), *dq)
        return q, dq

    def fun_jac(theta, want_jac):
        m = model.with_params(full(theta))
        if not want_jac:
            q, _ = undistort(m, theta, False)
            res, _ = residual_jac(q, None, pk, False)
            return (res / _spread_ratio(q, spread_p) if scale_invariant else res), None
        q, (dqx, dqy) = undistort(m, theta, True)
        res, jac = residual_jac(q, (dqx, dqy), pk)
        if scale_invariant:
            rho = _spread_ratio(q, spread_p)
            qc = q - q.mean(axis=0)
            drho = (qc[:, 0] @ dqx + qc[:, 1] @ dqy) / (spread_p * rho)
            jac = jac / rho - np.outer(res / rho**2, drho)
            res = res / rho
        return res, jac

    lower, upper = centre_bounds(model, [names[k] for k in free], centre_margin)
    theta, nfev = lm(fun_jac, base[free], max_nfev, lower=lower, upper=upper)
    return model.with_params(full(theta)), nfev


def poly_degrees(start: PolyModel, options: FitOptions) -> list[int]:
    """The ladder 3, 5, ..., degree (from the start model's degree on)."""
    top = int(options.max_degree if options.degree == "auto" else options.degree)
    degrees = list(range(3, top + 1, 2))
    if not degrees or degrees[-1] != top:
        degrees.append(top)
    if start.degree > degrees[0]:
        degrees = [d for d in degrees if d >= start.degree] or [start.degree]
    return degrees


def opencv_stages(options: FitOptions, full_ladder: bool) -> list[tuple[str, ...]]:
    """Brown terms first, then all the terms asked for (rational ones are degenerate at 0)."""
    terms = options.terms
    first = tuple(t for t in terms if t in _BROWN)
    if not full_ladder or not first or not set(terms) - set(first):
        return [terms]
    return [first, terms]


def run_stages(start: DistortionModel, pk: Packed, options: FitOptions, full_ladder: bool,
               history: list[dict[str, Any]]) -> tuple[DistortionModel, list[str] | None,
                                                       list[Stage]]:
    """Fit `start` to the packed lines.

    Returns the fitted model, the names of the parameters fitted last (None: all), and for the
    polynomial the ladder (one `Stage` per degree, before the linear refinement).
    """
    if isinstance(start, PolyModel):
        degrees = poly_degrees(start, options) if full_ladder else [start.degree]
        ladder = poly_ladder(start, pk, degrees, options, history)
        best = ladder[-1]
        if options.degree == "auto" and full_ladder:
            # a degree with as many unknowns (its parameters, 2 per line) as residuals fits
            # them exactly: its BIC is -inf, not a choice
            dof = [s for s in ladder if s.model.n_params + 2 * pk.n_lines < len(pk.lid)]
            best = min(dof or ladder[:1], key=lambda s: s.bic)
            history.append({"stage": "auto", "degree": best.degree,
                            "n_params": best.model.n_params,
                            "rms_px": _rms(residuals(best.model, pk)), "nfev": 0})
        pm = best.model
        if options.refine:
            pm, rounds = linear_refine(pm, best.dq, pk)
            history.append({"stage": "linear", "degree": pm.degree, "n_params": pm.n_params,
                            "rms_px": _rms(residuals(pm, pk)), "nfev": rounds})
        return pm, None, ladder
    if isinstance(start, OpenCVModel):
        m: DistortionModel = start
        # the Brown stage starts the other terms from zero; a start that holds them already
        # (a warm start from a fit with the same terms) goes to the last stage directly
        warm = all(start.coeffs.get(t, 0.0) != 0.0 for t in options.terms if t not in _BROWN)
        stages = opencv_stages(options, full_ladder and not warm)
        for st in stages:
            rational = bool(set(st) - set(_BROWN) - {"s1", "s2", "s3", "s4"})
            m, nfev = fit_free(m, pk, ("cx", "cy", *st), options.max_nfev,
                               scale_invariant=rational, centre_margin=options.centre_margin)
            history.append({"stage": "lm", "degree": None, "terms": list(st),
                            "n_params": 2 + len(st), "rms_px": _rms(residuals(m, pk)),
                            "nfev": nfev})
        return m, ["cx", "cy", *stages[-1]], []
    m, nfev = fit_free(start, pk, start.param_names, options.max_nfev,
                       centre_margin=options.centre_margin)
    history.append({"stage": "lm", "degree": None, "n_params": m.n_params,
                    "rms_px": _rms(residuals(m, pk)), "nfev": nfev})
    return m, None, []
