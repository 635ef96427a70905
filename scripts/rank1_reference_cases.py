#!/usr/bin/env python3
"""Reference cases for P(||X|| <= rho), X ~ N2(mu, Sigma), at rank-1 and near-rank-1 Sigma.

Writes crates/domain/tests/data/link_rank_one_cases.json, read by
crates/domain/tests/domain/link_rank_one_cases.rs (Exact within 1e-10 absolute).

Rerun (mpmath 1.4.1 was used; any 1.x should give the same digits):

    python3 -m venv /tmp/mpvenv && /tmp/mpvenv/bin/pip install mpmath==1.4.1
    /tmp/mpvenv/bin/python scripts/rank1_reference_cases.py    # ~5 min of CPU, 430 cases

The cases are drawn from a seeded generator, so a rerun with the same mpmath writes the same
file; it prints one line per case on stderr and the two integrals' largest disagreement.

What the values are. Every input (mu, Sigma, rho) is a binary64 number written as its
shortest round-tripping decimal (Python's repr; the test parses the strings with Rust's
correctly rounded parser). The reference is computed from those exact binary numbers in
50-digit arithmetic:

* rank 1 (det Sigma = 0 exactly, checked with rationals; the entries are built as products of
  26-bit numbers, so Sigma = v v^T holds exactly in binary64): with Sigma = sigma^2 u u^T,
  Delta = mu + sigma z u, z ~ N(0, 1), and ||Delta||^2 <= rho^2 is the quadratic
  sigma^2 z^2 + 2 sigma (mu.u) z + ||mu||^2 - rho^2 <= 0: P = Phi(z2) - Phi(z1) between its
  real roots, 0 if there are none; 1 - P = Phi(z1) + Phi(-z2).
* near rank 1 (det > 0 exactly; ratios lambda_min/lambda_max from 1e-8 down to the ~1e-17 that
  rounding leaves): the exact eigen-decomposition of the stored matrix (in 50 digits), then
  P = integral over the minor-axis coordinate y1 of phi(y1; m1, lambda_min) *
  P(|y2| <= sqrt(rho^2 - y1^2) | y1), y2 ~ N(m2, lambda_max), by tanh-sinh (mpmath.quad) on
  [m1 +- 45 sigma_1] cut at +-rho (the mass left out is below exp(-1000)), split at the density
  peak, at multiples of sigma_1 and where the inner probability switches on. Checked against a
  second, different integral: over the major-axis coordinate, whose inner factor is a sharp
  step in y2, split at its transition points. The two must agree to 1e-32 absolute (relative
  1e-25 for tiny P); the largest disagreement is printed and stored in "meta".

Categories: orientation of the covariance's axis relative to the mean (radial, tangential,
oblique, axis-aligned, and wide links with sigma_max from 0.3 rho to 2000 rho), means inside /
near / outside the circle (P from 0 and 1e-12 up to 1 - 1e-12 and 1), rho from 0.5 to 50,
sigma_max / rho from 1e-4 up, and the
"numerically rank-1" covariances an EKF update produces (P - P H^T (H P H^T + R)^-1 H P with
a nearly noiseless measurement, computed in binary64).
"""

import json
import math
import os
import random
import sys
from fractions import Fraction

import mpmath
from mpmath import mp, mpf

mp.dps = 50
OUT = os.path.join(
    os.path.dirname(os.path.abspath(__file__)),
    "..",
    "crates",
    "domain",
    "tests",
    "data",
    "link_rank_one_cases.json",
)
DIGITS = 30
AGREEMENT = mpf("1e-32")


# ----------------------------------------------------------------------------- inputs


def round_bits(x, bits=26):
    """x rounded to `bits` significant bits (so that products of two are exact in binary64)."""
    if x == 0.0:
        return 0.0
    m, e = math.frexp(x)
    return math.ldexp(round(m * (1 << bits)), e - bits)


def exact_rank_one(sigma, ux, uy):
    """Sigma = v v^T with v = sigma*u rounded to 26 bits: exactly rank 1 in binary64."""
    p, q = round_bits(sigma * ux), round_bits(sigma * uy)
    a, b, c = p * p, p * q, q * q
    assert Fraction(a) * Fraction(c) == Fraction(b) ** 2, (p, q)
    return [[a, b], [b, c]]


def det_exact(s):
    return Fraction(s[0][0]) * Fraction(s[1][1]) - Fraction(s[0][1]) * Fraction(s[1][0])


def rounded_covariance(l_major, l_minor, ux, uy):
    """lambda_major u u^T + lambda_minor n n^T, entries rounded to binary64; nudged (diagonal
    up by ulps) until its exact determinant is >= 0, so that it is PSD."""
    nx, ny = -uy, ux
    a = l_major * ux * ux + l_minor * nx * nx
    b = l_major * ux * uy + l_minor * nx * ny
    c = l_major * uy * uy + l_minor * ny * ny
    s = [[a, b], [b, c]]
    while det_exact(s) < 0:
        s = [[math.nextafter(s[0][0], math.inf), b], [b, math.nextafter(s[1][1], math.inf)]]
    return s


def ekf_covariance(rng, sigma, ux, uy, r_ratio):
    """A prior sigma^2 I (times a random shape), updated by a scalar measurement along n = u^perp
    with noise r_ratio * prior variance: the posterior is numerically rank 1 along u. binary64."""
    nx, ny = -uy, ux
    k = rng.uniform(0.5, 2.0)
    # Prior P with its own correlation.
    p00, p01, p11 = sigma * sigma * k, 0.3 * sigma * sigma, sigma * sigma / k
    # H = n^T, S = H P H^T + R, K = P H^T / S, P+ = P - K H P.
    ph0, ph1 = p00 * nx + p01 * ny, p01 * nx + p11 * ny
    s = nx * ph0 + ny * ph1
    s = s + r_ratio * s
    a = p00 - ph0 * ph0 / s
    b = p01 - ph0 * ph1 / s
    c = p11 - ph1 * ph1 / s
    m = [[a, b], [b, c]]
    while det_exact(m) < 0 or a < 0 or c < 0:
        m = [
            [math.nextafter(m[0][0], math.inf), b],
            [b, math.nextafter(m[1][1], math.inf)],
        ]
        a, c = m[0][0], m[1][1]
    return m


# ----------------------------------------------------------------------------- references


def eigen(s):
    """Exact (50-digit) eigen-decomposition of the stored symmetric matrix: (l_minor, l_major,
    u = major axis, n = minor axis)."""
    a, b, c = mpf(s[0][0]), mpf(s[0][1]), mpf(s[1][1])
    half_trace = (a + c) / 2
    radius = mp.sqrt(((a - c) / 2) ** 2 + b * b)
    l_major = half_trace + radius
    det = a * c - b * b
    l_minor = det / l_major if l_major > 0 else mpf(0)
    if a >= c:
        vx, vy = l_major - c, b
    else:
        vx, vy = b, l_major - a
    norm = mp.sqrt(vx * vx + vy * vy)
    ux, uy = vx / norm, vy / norm
    return l_minor, l_major, (ux, uy), (-uy, ux)


def rank_one_reference(mu, s, rho):
    l_minor, l_major, (ux, uy), _ = eigen(s)
    assert l_minor == 0
    mx, my, rho = mpf(mu[0]), mpf(mu[1]), mpf(rho)
    sigma = mp.sqrt(l_major)
    along = mx * ux + my * uy
    disc = along * along - (mx * mx + my * my - rho * rho)
    if disc <= 0:
        return mpf(0), mpf(1)
    root = mp.sqrt(disc)
    z1 = (-along - root) / sigma
    z2 = (-along + root) / sigma
    p = mp.ncdf(z2) - mp.ncdf(z1)
    q = mp.ncdf(z1) + mp.ncdf(-z2)
    return p, q


def interval(h, m, s):
    """P(-h <= Y <= h), Y ~ N(m, s^2)."""
    return mp.ncdf((h - m) / s) - mp.ncdf((-h - m) / s)


def quad_pieces(f, points):
    points = sorted(set(points))
    total = mpf(0)
    for lo, hi in zip(points, points[1:]):
        if hi > lo:
            total += mp.quad(f, [lo, hi], method="tanh-sinh")
    return total


def near_rank_one_reference(mu, s, rho):
    """(P, 1 - P, |difference of the two integrals|)."""
    l_minor, l_major, (ux, uy), (nx, ny) = eigen(s)
    assert l_minor > 0
    mx, my, rho = mpf(mu[0]), mpf(mu[1]), mpf(rho)
    m1 = mx * nx + my * ny
    m2 = mx * ux + my * uy
    s1, s2 = mp.sqrt(l_minor), mp.sqrt(l_major)
    norm = 1 / mp.sqrt(2 * mp.pi)

    def half_chord(y):
        return mp.sqrt(max(rho * rho - y * y, mpf(0)))

    # (A) outer over the minor axis y1.
    lo, hi = max(-rho, m1 - 45 * s1), min(rho, m1 + 45 * s1)
    if lo >= hi:
        p_a = mpf(0)
    else:
        pts = [lo, hi, mpf(0)]
        for k in (-45, -30, -20, -12, -8, -5, -3, -1.5, 0, 1.5, 3, 5, 8, 12, 20, 30, 45):
            pts.append(m1 + k * s1)
        for j in range(-10, 11):
            hh = abs(m2) + j * s2
            if 0 <= hh <= rho:
                y = mp.sqrt(rho * rho - hh * hh)
                pts += [y, -y]
        pts = [p for p in pts if lo <= p <= hi]

        def fa(y):
            return norm / s1 * mp.exp(-((y - m1) ** 2) / (2 * l_minor)) * interval(
                half_chord(y), m2, s2
            )

        p_a = quad_pieces(fa, pts)

    # (B) outer over the major axis y2: the inner factor is a step of width ~s1 in y1.
    lo, hi = max(-rho, m2 - 45 * s2), min(rho, m2 + 45 * s2)
    if lo >= hi:
        p_b = mpf(0)
    else:
        pts = [lo, hi, mpf(0)]
        for k in (-45, -30, -20, -12, -8, -5, -3, -1.5, 0, 1.5, 3, 5, 8, 12, 20, 30, 45):
            pts.append(m2 + k * s2)
        # Where h(y2) = |m1| + j s1: the inner probability's transition.
        for j in [-45, -30, -20, -12, -8, -5, -3, -2, -1, 0, 1, 2, 3, 5, 8, 12, 20, 30, 45]:
            hh = abs(m1) + j * s1
            if 0 <= hh <= rho:
                y = mp.sqrt(rho * rho - hh * hh)
                pts += [y, -y]
        pts = [p for p in pts if lo <= p <= hi]

        def fb(y):
            return norm / s2 * mp.exp(-((y - m2) ** 2) / (2 * l_major)) * interval(
                half_chord(y), m1, s1
            )

        p_b = quad_pieces(fb, pts)
    return p_a, 1 - p_a, abs(p_a - p_b)


# ----------------------------------------------------------------------------- geometry


def rank_one_p(d, alpha, rho, sigma):
    """Rank-1 P in binary64-ish (design only) for |mu| = d, axis at angle alpha to mu."""
    m1 = d * math.sin(alpha)
    t0 = d * math.cos(alpha)
    disc = rho * rho - m1 * m1
    if disc <= 0:
        return 0.0
    h = math.sqrt(disc)
    phi = lambda x: 0.5 * math.erfc(-x / math.sqrt(2))
    return phi((h - t0) / sigma) - phi((-h - t0) / sigma)


def solve_distance(alpha, rho, sigma, target):
    """|mu| near rho (outside the centre) where the rank-1 P equals `target` (bisection in log)."""
    lo, hi = rho - 60 * sigma, rho + 60 * sigma
    lo = max(lo, 0.0)

    def g(d):
        p = rank_one_p(d, alpha, rho, sigma)
        return math.log(max(p, 1e-300)) - math.log(target)

    if g(lo) < 0 or g(hi) > 0:
        return None
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if g(mid) > 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


TARGETS = [1e-12, 1e-9, 1e-6, 1e-3, 0.05, 0.3, 0.5, 0.7, 0.95, 1 - 1e-3, 1 - 1e-6, 1 - 1e-9,
           1 - 1e-12]
RHOS = [0.5, 1.0, 2.5, 7.0, 20.0, 50.0]
SIGMA_OVER_RHO = [1e-4, 1e-3, 1e-2, 0.1]


def mean_for(rng, orientation, rho, sigma, target):
    """(mu direction psi, axis angle alpha relative to mu, |mu|) for a design target P."""
    psi = rng.uniform(0, 2 * math.pi)
    if orientation == "radial":
        alpha = 0.0 if rng.random() < 0.5 else math.pi
    elif orientation == "tangential":
        alpha = math.pi / 2
    elif orientation == "near_tangential":
        alpha = math.pi / 2 - rng.choice([1, -1]) * rng.uniform(0.2, 3) * sigma / rho
    elif orientation == "axis_aligned":
        psi = rng.choice([0.0, math.pi / 2, math.pi, 3 * math.pi / 2])
        alpha = rng.choice([0.0, math.pi / 2])
    else:
        alpha = rng.choice([math.pi / 6, math.pi / 4, math.pi / 3, rng.uniform(0.1, 1.45)])
    if alpha == math.pi / 2 or orientation == "near_tangential":
        # Tangential: P depends on the gap rho - |mu| on the scale sigma^2 / rho.
        if target is None:
            d = rho + rng.uniform(0.1, 5) * sigma * sigma / rho
        else:
            h = sigma * math.sqrt(2) * mpmath_erfinv_float(min(target, 1 - 1e-15))
            d = math.sqrt(max(rho * rho - h * h, 0.0))
    else:
        d = solve_distance(alpha, rho, sigma, target) if target is not None else None
        if d is None:
            d = rho + rng.choice([1, -1]) * rng.uniform(8, 20) * sigma
    return psi, alpha, d


def mpmath_erfinv_float(p):
    return float(mpmath.erfinv(mpf(p)))


# ----------------------------------------------------------------------------- cases


def make_cases():
    rng = random.Random(20240611)
    designs = []
    orientations = ["radial", "tangential", "near_tangential", "oblique", "axis_aligned"]
    # Exact rank 1: every rho x sigma/rho x orientation, two targets each.
    for rho in RHOS:
        for sr in SIGMA_OVER_RHO:
            for orientation in orientations:
                for target in rng.sample(TARGETS, 2):
                    designs.append(("rank1", orientation, rho, sr * rho, target, 0.0))
    # Rank 1, the reported failure: |mu| ~ rho = 50, sigma ~ 5e-3, P ~ 0.5.
    for orientation in orientations:
        for target in (0.5, 0.3, 1e-6, 1 - 1e-6):
            designs.append(("rank1", orientation, 50.0, 5e-3, target, 0.0))
    # Rank 1 with no intersection (P = 0) and far inside (P = 1).
    for rho in RHOS:
        designs.append(("rank1", "tangential", rho, 1e-3 * rho, None, 0.0))
        designs.append(("rank1", "radial_inside", rho, 1e-2 * rho, None, 0.0))
    # Near rank 1.
    for ratio in (1e-8, 1e-10, 1e-12, 1e-14, 1e-16):
        for orientation in orientations:
            for _ in range(4):
                rho = rng.choice(RHOS)
                sr = rng.choice(SIGMA_OVER_RHO[:3])
                target = rng.choice(TARGETS)
                designs.append(("near_rank1", orientation, rho, sr * rho, target, ratio))
    for orientation in ("tangential", "radial", "oblique"):
        for target in (0.5, 1e-3):
            designs.append(("near_rank1", orientation, 50.0, 5e-3, target, 1e-12))
    # Wide links (sigma_max comparable to rho or far beyond it, mean anywhere within 2 rho):
    # the chord's both ends matter, and with sigma_max = 2000 rho and ratio 1e-8 the
    # minor-axis window covers the whole disk.
    for sr in (0.3, 1.0, 3.0):
        for ratio in (0.0, 1e-8, 1e-12, 1e-16):
            for _ in range(2):
                rho = rng.choice(RHOS)
                designs.append(("rank1" if ratio == 0 else "near_rank1", "wide", rho, sr * rho,
                                None, ratio))
    for _ in range(4):
        rho = rng.choice(RHOS)
        designs.append(("near_rank1", "wide", rho, 2000 * rho, None, 1e-8))
    # EKF-like numerically rank-1 posteriors.
    for _ in range(24):
        rho = rng.choice(RHOS)
        orientation = rng.choice(["radial", "tangential", "oblique"])
        target = rng.choice(TARGETS)
        designs.append(("ekf", orientation, rho, 1e-3 * rho * rng.choice([1, 5]), target,
                        rng.choice([1e-10, 1e-13, 1e-16])))

    cases = []
    worst_check = mpf(0)
    for kind, orientation, rho, sigma, target, ratio in designs:
        if orientation == "wide":
            psi, alpha = rng.uniform(0, 2 * math.pi), rng.uniform(0, math.pi)
            d = rho * rng.uniform(0, 2)
            orientation_name = orientation
        elif orientation == "radial_inside":
            psi = rng.uniform(0, 2 * math.pi)
            alpha, d = rng.uniform(0, math.pi), rho * rng.uniform(0.2, 0.9)
            orientation_name = "inside"
        else:
            psi, alpha, d = mean_for(rng, orientation, rho, sigma, target)
            orientation_name = orientation
        mu = [d * math.cos(psi), d * math.sin(psi)]
        if orientation == "axis_aligned":
            mu = [0.0 if abs(x) < 1e-9 * d else x for x in mu]
        ux, uy = math.cos(psi + alpha), math.sin(psi + alpha)
        if orientation == "axis_aligned":
            ux, uy = round(ux), round(uy)
        if kind == "rank1":
            s = exact_rank_one(sigma, ux, uy)
        elif kind == "near_rank1":
            s = rounded_covariance(sigma * sigma, ratio * sigma * sigma, ux, uy)
        else:
            s = ekf_covariance(rng, sigma, ux, uy, ratio)
        det = det_exact(s)
        assert det >= 0
        if det == 0:
            p, q = rank_one_reference(mu, s, rho)
            method, check = "closed_form", mpf(0)
            ratio_actual = mpf(0)
        else:
            p, q, check = near_rank_one_reference(mu, s, rho)
            method = "quadrature"
            l_minor, l_major, _, _ = eigen(s)
            ratio_actual = l_minor / l_major
            scale = max(min(p, q), mpf("1e-7"))
            assert check <= AGREEMENT or check <= mpf("1e-25") * scale, (mu, s, rho, p, check)
            worst_check = max(worst_check, check)
        cases.append(
            {
                "id": len(cases),
                "category": f"{kind}_{orientation_name}",
                "mu": [repr(mu[0]), repr(mu[1])],
                "sigma": [[repr(s[0][0]), repr(s[0][1])], [repr(s[1][0]), repr(s[1][1])]],
                "rho": repr(float(rho)),
                "ratio": mpmath.nstr(ratio_actual, 6),
                "sigma_major_over_rho": mpmath.nstr(mp.sqrt(eigen(s)[1]) / rho, 6),
                "method": method,
                "p_exact": float(p),
                "p_exact_str": mpmath.nstr(p, DIGITS, min_fixed=-1, max_fixed=-1)
                if p != 0 else "0",
                "q_exact_str": mpmath.nstr(q, DIGITS, min_fixed=-1, max_fixed=-1)
                if q != 0 else "0",
            }
        )
        print(f"{len(cases) - 1:4d} {kind:10s} {orientation_name:15s} rho {rho:5} "
              f"P {mpmath.nstr(p, 8):>14s} {method}", file=sys.stderr)
    return cases, worst_check


def main():
    cases, worst_check = make_cases()
    ps = [mpf(c["p_exact_str"]) for c in cases]
    meta = {
        "description": (
            "Reference cases for P(||X||_2 <= rho), X ~ N2(mu, sigma), sigma rank 1 or nearly "
            "(lambda_min/lambda_max down to 1e-8 and below, and exactly 0). Inputs are binary64 "
            "numbers written as round-tripping decimal strings. p_exact_str / q_exact_str: "
            "P and 1 - P to 30 significant digits, from the exact inputs in 50-digit "
            "arithmetic: the closed form Phi(z2) - Phi(z1) for rank 1, two independent "
            "tanh-sinh integrals (over the minor and over the major axis) otherwise."
        ),
        "generator": "scripts/rank1_reference_cases.py",
        "mpmath_version": mpmath.__version__,
        "precision_digits": mp.dps,
        "largest_disagreement_of_the_two_integrals": mpmath.nstr(worst_check, 3),
        "n_cases": len(cases),
        "n_exact_rank_one": sum(c["method"] == "closed_form" for c in cases),
        "p_range": [mpmath.nstr(min(ps), 3), mpmath.nstr(max(ps), 3)],
    }
    with open(OUT, "w") as f:
        json.dump({"meta": meta, "cases": cases}, f, indent=1)
        f.write("\n")
    print(f"wrote {len(cases)} cases to {os.path.normpath(OUT)}; integrals agree to "
          f"{mpmath.nstr(worst_check, 3)}", file=sys.stderr)


if __name__ == "__main__":
    main()
