"""Derive the full 8-state MK robot model from first principles and write ``fmu_src/mk_full_model.py``.

    python docs/full_model/derive.py [--out PATH]

Needs sympy (the ``test`` extra).  The output is deterministic: the same sympy and ruff give the
same bytes (``tests/test_full_model.py`` regenerates it into a temporary file and compares).

**Geometry** (Muszyński & Wronka 2003, section 2; the frame turns with the heading θ):
``e_f = (cos θ, sin θ, 0)`` forward, ``e_a = (−sin θ, cos θ, 0)`` along the axle (to the left),
``e_z`` up.  The axle centre is at ``P = (x, y, R)``; wheel 1 at ``P + d·e_a`` (left), wheel 2 at
``P − d·e_a`` (right), so that the paper's ``θ = R/(2d)·(φ2 − φ1)`` turns left when wheel 2 runs
faster.  All rotation angles about the axle are measured in the sense of forward rolling (positive
about ``e_a``): a wheel's absolute angle is ``ψ_i = φ_i + α`` (``φ_i`` relative to the body, as in the
paper), and the body's pitch ``α`` (0: hanging straight down) puts its centre at
``P − l·(sin α·e_f + cos α·e_z)``: **α > 0 is the body's centre behind the axle**.

* wheels: homogeneous rings, mass mk, radius R: inertia mk·R² about the axle, mk·R²/2 about a diameter;
* axle: a thin rod, mass mo, length 2d, along ``e_a``: inertia mo·(2d)²/12 = mo·d²/3 about a transverse axis;
* body: a thin cylindrical shell, mass mc, radius rc, length 2lc, its axis parallel to the axle:
  inertia mc·rc² about its own axis (the pitch axis), mc·(rc²/2 + lc²/3) about any transverse axis.
  Why a shell: the paper's M(α) has the body's yaw inertia mc·(rc²/2 + lc²/3 + l²·sin²α).  Only the
  l²·sin²α of the parallel-axis shift depends on α, so the body's own yaw inertia does not change as it
  pitches: its axis is parallel to the axle (a cylinder hanging along the pendulum would give
  rc²/2·cos²α + (rc²/4 + lc²/3)·sin²α).  And rc²/2 + lc²/3 is the transverse inertia of a thin
  shell (a solid cylinder has rc²/4 + lc²/3).  The pitch inertia of the same shell is mc·rc².

**Constraints** (no slip, horizontal floor): each wheel's contact point is at rest.  With
``θ = R/(2d)·(φ2 − φ1)`` (the integrable half of the rolling conditions, which the paper writes as a
coordinate) two non-integrable constraints remain on ``q = (x, y, φ1, φ2, α)``: no lateral speed,
``−ẋ sin θ + ẏ cos θ = 0``, and the axle's forward speed ``v = R/2·(ψ̇1 + ψ̇2) = R/2·(φ̇1 + φ̇2) + R·α̇``.
The paper's quasi-velocities (1) parametrise the velocities that satisfy them, ``q̇ = S(q)·η``:
``η_i = R/2·φ̇_i`` (as in (3)) and ``η3 = R·α̇``, so ``v = η1 + η2 + η3`` — the paper's odometry (11),
sign included.  :func:`derive` checks that every contact point is then at rest.

**Dynamics**: Lagrange's equations with multipliers, the multipliers eliminated by projecting on the
admissible velocities (Maggi's form): ``Sᵀ·(d/dt ∂L/∂q̇ − ∂L/∂q − Q) = 0`` with ``q̇ = S·η``, which gives
``M(α)·η̇ = f(α, η, u)``.  ``Q``: the motor torques u_i act between body and wheel i on the relative
angle φ_i (virtual work ``u_i·δφ_i``; the body's reaction is in it), hub friction ``−k1·φ̇_i`` likewise
(the paper's (4d²k1/R²)·η_i, see :func:`paper_terms`); gravity g through ``V = mc·g·l·(1 − cos α)``.
"""

from __future__ import annotations

import argparse
import functools
import subprocess
import sys
from pathlib import Path
from typing import Any, NamedTuple

import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

ROOT = Path(__file__).resolve().parents[2]
OUTPUT = ROOT / "fmu_src" / "mk_full_model.py"

#: Parameter names in the order of ``mk_variables.ROBOT`` (without the frozen alpha), then g.
PARAMETERS = ("R", "d", "l", "lc", "rc", "mc", "mo", "mk", "k1", "g")
#: The paper's state (1).
STATE = ("x", "y", "phi1", "phi2", "alpha", "eta1", "eta2", "eta3")
#: Code names where the paper's name is a bad Python name (``l``: ruff E741).
CODE_NAMES = {"l": "ell"}


class Derivation(NamedTuple):
    """The derived model, as sympy expressions in plain symbols (see :func:`symbols`)."""

    mass: sp.Matrix  # M(α), 3×3, of the equations M·η̇ = f [kg]
    force: sp.Matrix  # f(α, η, u), 3×1 [N]
    kinetic: sp.Expr  # T in η [J], as ηᵀMη/2 (checked equal to the bodies' energies)
    potential: sp.Expr  # V [J]
    velocity: sp.Matrix  # S·η: (ẋ, ẏ, φ̇1, φ̇2, α̇), with the symbol theta for the heading


def symbols() -> dict[str, sp.Symbol]:
    """Every plain symbol of the model by name: parameters (positive), state, torques, and the η̇."""
    table = {name: sp.Symbol(name, positive=True) for name in PARAMETERS}
    table["k1"] = sp.Symbol("k1", nonnegative=True)
    table.update({name: sp.Symbol(name, real=True) for name in (*STATE, "u1", "u2", "deta1", "deta2", "deta3")})
    return table


def _check(holds: bool, what: str) -> None:
    """A step of the derivation that must hold (not ``assert``: ``python -O`` would skip it)."""
    if not holds:
        raise RuntimeError(f"derive.py: {what}")


def _cross(a: sp.Matrix, b: sp.Matrix) -> sp.Matrix:
    return sp.Matrix(a).cross(sp.Matrix(b))


def _reduce(expr: sp.Expr, trig: dict[sp.Expr, sp.Symbol]) -> sp.Expr:
    """``expr`` with sin, cos of θ and α as symbols, reduced by sin² + cos² = 1 (cos θ, cos α to degree 1)."""
    st, ct, sa, ca = trig.values()
    e = sp.expand(expr.subs(trig))
    e = sp.rem(e, st**2 + ct**2 - 1, ct) if e.has(ct) else e
    e = sp.rem(sp.expand(e), sa**2 + ca**2 - 1, ca) if e.has(ca) else e
    return sp.expand(e)


@functools.cache
def derive() -> Derivation:
    """Lagrange's equations with the two no-slip constraints, projected on the quasi-velocities η.

    The heading θ is carried as a sixth coordinate with its (integrable) constraint
    ``θ̇ = R/(2d)·(φ̇2 − φ̇1)`` among the velocity constraints: the same equations as with θ written
    out in φ1, φ2, and sin θ, cos θ stay plain symbols to reduce.
    """
    s = symbols()
    R, d, l, lc, rc, mc, mo, mk, k1, g = (s[n] for n in PARAMETERS)  # noqa: E741 - the paper's names
    t = sp.Symbol("t", real=True)
    names = ("x", "y", "theta", "phi1", "phi2", "alpha")
    fx, fy, fth, fp1, fp2, fal = (sp.Function(n, real=True)(t) for n in names)
    q = sp.Matrix([fx, fy, fth, fp1, fp2, fal])
    qd = q.diff(t)
    ef = sp.Matrix([sp.cos(fth), sp.sin(fth), 0])
    ea = sp.Matrix([-sp.sin(fth), sp.cos(fth), 0])
    ez = sp.Matrix([0, 0, 1])
    eye = sp.eye(3)

    axle = sp.Matrix([fx, fy, R])
    wheels = []  # (centre, angular velocity): wheel 1 left (+d e_a), wheel 2 right
    for sign, phi in ((1, fp1), (-1, fp2)):
        wheels.append((axle + sign * d * ea, fth.diff(t) * ez + (phi + fal).diff(t) * ea))  # spin ψ̇_i = φ̇_i + α̇
    ring = mk * R**2 / 2 * eye + mk * R**2 / 2 * ea * ea.T
    parts = [(mk, centre, omega, ring) for centre, omega in wheels]  # (mass, centre, ω, inertia about the centre)
    parts.append((mo, axle, fth.diff(t) * ez + fal.diff(t) * ea, mo * d**2 / 3 * (eye - ea * ea.T)))
    shell = mc * rc**2 * ea * ea.T + mc * (rc**2 / 2 + lc**2 / 3) * (eye - ea * ea.T)
    body = axle - l * (sp.sin(fal) * ef + sp.cos(fal) * ez)
    parts.append((mc, body, fth.diff(t) * ez + fal.diff(t) * ea, shell))

    kinetic = sp.Integer(0)
    for mass, centre, omega, inertia in parts:
        v = centre.diff(t)
        kinetic += mass * (v.T * v)[0] / 2 + (omega.T * inertia * omega)[0] / 2
    potential = mc * g * l * (1 - sp.cos(fal))
    lagrangian = kinetic - potential

    eta = sp.Matrix([sp.Function(n, real=True)(t) for n in ("eta1", "eta2", "eta3")])
    v_axle = eta[0] + eta[1] + eta[2]
    qd_eta = sp.Matrix(
        [
            v_axle * sp.cos(fth),
            v_axle * sp.sin(fth),
            (eta[1] - eta[0]) / d,  # = R/(2d)·(φ̇2 − φ̇1)
            2 * eta[0] / R,
            2 * eta[1] / R,
            eta[2] / R,
        ]
    )
    S = qd_eta.jacobian(eta)
    to_eta = dict(zip(qd, qd_eta, strict=True))
    plain = {
        **{e.diff(t): s[f"deta{i + 1}"] for i, e in enumerate(eta)},
        **{e: s[f"eta{i + 1}"] for i, e in enumerate(eta)},
    }
    theta, alpha = sp.Symbol("theta", real=True), s["alpha"]
    trig = {
        sp.sin(fth): sp.Symbol("st"),
        sp.cos(fth): sp.Symbol("ct"),
        sp.sin(fal): sp.Symbol("sa"),
        sp.cos(fal): sp.Symbol("ca"),
    }
    coordinates = dict(zip(q, (s["x"], s["y"], theta, s["phi1"], s["phi2"], alpha), strict=True))

    def plain_of(expr: sp.Expr) -> sp.Expr:
        return _reduce(expr.subs(plain), trig).subs(coordinates)

    for centre, omega in wheels:  # the constraints: each contact point at rest
        contact = centre.diff(t) + _cross(omega, -R * ez)
        _check(contact.subs(to_eta).applyfunc(plain_of) == sp.zeros(3, 1), "the kinematics violate no-slip")

    generalised = sp.Matrix([0, 0, 0, s["u1"] - k1 * qd[3], s["u2"] - k1 * qd[4], 0])
    lagrange = sp.Matrix(
        [lagrangian.diff(qd[j]).diff(t) - lagrangian.diff(q[j]) - generalised[j] for j in range(len(q))]
    )
    qdd_eta = qd_eta.diff(t).subs(to_eta)
    projected = (S.T * lagrange.subs(dict(zip(qd.diff(t), qdd_eta, strict=True))).subs(to_eta)).applyfunc(plain_of)

    deta = sp.Matrix([s["deta1"], s["deta2"], s["deta3"]])
    back = {v: k.subs(coordinates) for k, v in trig.items()}
    mass = projected.jacobian(deta).applyfunc(lambda e: sp.factor_terms(sp.collect(e, list(back))).subs(back))
    force = (-projected.subs({k: 0 for k in deta})).applyfunc(
        lambda e: sp.factor_terms(sp.collect(e, list(back))).subs(back)
    )
    _check((mass * deta - force - projected.subs(back)).applyfunc(sp.expand) == sp.zeros(3, 1), "M·η̇ − f")
    _check((mass - mass.T).applyfunc(sp.expand) == sp.zeros(3, 3), "M must be symmetric")
    for expr in [*mass, *force]:  # the equations of motion do not depend on where the robot is
        _check(not expr.free_symbols & {s["x"], s["y"], theta, s["phi1"], s["phi2"]}, f"{expr} depends on the pose")

    etas = sp.Matrix([s["eta1"], s["eta2"], s["eta3"]])
    kinetic_eta = plain_of(kinetic.subs(to_eta))
    _check(sp.expand(kinetic_eta.subs(back) - (etas.T * mass * etas)[0] / 2) == 0, "T = ηᵀMη/2")
    velocity = qd_eta.subs(plain).subs(coordinates)
    return Derivation(
        mass=mass,
        force=force,
        kinetic=(etas.T * mass * etas)[0] / 2,
        potential=potential.subs(coordinates),
        velocity=sp.Matrix([velocity[0], velocity[1], velocity[3], velocity[4], velocity[5]]),
    )


def paper_terms() -> dict[str, Any]:
    """The paper's (4) for the same symbols: ``M``, the Coriolis part of ``N``, its friction part, ``B``."""
    s = symbols()
    R, d, l, lc, rc, mc, mo, mk, k1 = (s[n] for n in PARAMETERS[:-1])  # noqa: E741
    e1, e2, al = s["eta1"], s["eta2"], s["alpha"]
    body = mc * (rc**2 / 2 + lc**2 / 3 + l**2 * sp.sin(al) ** 2)
    a = (mc + sp.Rational(4, 3) * mo + 8 * mk) * d**2 + mk * R**2 + body
    b = (mc + sp.Rational(2, 3) * mo) * d**2 - mk * R**2 - body
    return {
        "M": sp.Matrix([[a, b], [b, a]]),
        "coriolis": sp.Matrix([-2 * mc * l * e2 * (e2 - e1) * sp.sin(al), 2 * mc * l * e1 * (e2 - e1) * sp.sin(al)]),
        "friction": sp.Matrix([4 * d**2 * k1 / R**2 * e1, 4 * d**2 * k1 / R**2 * e2]),
        "B": 2 * d**2 / R * sp.eye(2),
    }


# -- code generation -------------------------------------------------------------------------------------

_HEADER = '''"""The full 8-state MK robot model: GENERATED by docs/full_model/derive.py (sympy {sympy}) — do not edit.

Regenerate with ``python docs/full_model/derive.py``; ``tests/test_full_model.py`` checks that the
script still writes these bytes.  Plain Python, ``math`` only (it is to run inside the plant FMU).

State (1) of Muszyński & Wronka 2003: ``(x, y, phi1, phi2, alpha, eta1, eta2, eta3)`` in m, m, rad,
rad, rad, m/s, m/s, m/s, with ``eta_i = (R/2)·dphi_i/dt`` (wheel angles relative to the body) and
``eta3 = R·dalpha/dt``; the axle centre moves at ``eta1 + eta2 + eta3`` along the heading
``theta = R/(2d)·(phi2 − phi1)`` (the paper's odometry (11)).  ``alpha`` is the body's pitch about
the axle, 0 hanging down, **positive with the body's centre behind the axle** (the sense of forward
rolling, the sense in which (11) adds ``+R·dalpha/dt``).  Dynamics ``M(alpha)·deta = f``: Lagrange's
equations with the two no-slip constraints, projected on the quasi-velocities (the derivation and
the geometry are in the script's docstring).  The body is a thin cylindrical shell with its axis
parallel to the axle (what the paper's M(alpha) implies): pitch inertia about the axle
``mc·(rc² + l²)``.

**The reduction to the paper's (4)** (alpha held fixed, eta3 = deta3 = 0, the (eta1, eta2) rows):
``d²·M[:2, :2]`` is the paper's M(alpha) exactly; the rows' input term is ``(2/R)·u``, so ``d²`` times
them gives B = (2d²/R)·I and the friction (4d²k1/R²)·eta_i exactly: (4) is these equations scaled by
d² (equivalently, the wheels' torque balances scaled by 2d²/R).  The Coriolis terms of N here are
``(+2·mc·l·eta2·(eta2 − eta1)·sin(alpha), −2·mc·l·eta1·(eta2 − eta1)·sin(alpha))``: the paper's form
and size with the **opposite sign**.  The paper's N is this model's with alpha → −alpha, i.e. it
puts the body's centre *ahead* of the axle for alpha > 0, while its (11) (``+R·dalpha/dt``) puts it
behind.  For a body hanging below the axle the two cannot both hold (they would for a body above
it); M depends on sin²(alpha) and cannot tell.  Everything at alpha = 0 (the paper's runs) is
unaffected.  (Newton-Euler for the body's centre off the axle gives this model's sign:
``tests/test_full_model.py``.)

**Notes for a plant.**  Equal positive torques swing the body forward (its reaction; alpha decreases)
and, since the pitch inertia mc·(rc² + l²) is below mc·l·R for the paper's robot, the axle first
moves *backward*; on average the cart accelerates forward at 2u/(R·(mc + mo + 4mk)).  The body's
free swing (wheels rolling) is at ~11 rad/s for the paper's robot: RK4 needs h ≈ 0.002 s for a
relative energy drift below 1e-8 over 10 s (7.6e-6 at h = 0.01).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

__all__ = ["FullRobot", "derivatives", "energy", "forces", "kinetic_energy", "mass_matrix", "potential_energy"]

State = tuple[float, float, float, float, float, float, float, float]
Vector3 = tuple[float, float, float]
Matrix3 = tuple[Vector3, Vector3, Vector3]


class FullRobot(NamedTuple):
    """Parameters of the full model: those of ``mk_model.Robot`` without the frozen alpha, and g.

    Lengths in m, masses in kg, ``k1`` in kg·m²/s (hub friction torque per relative wheel rate),
    ``g`` in m/s².
    """

    R: float
    d: float
    l: float  # noqa: E741 - the paper's name
    lc: float
    rc: float
    mc: float
    mo: float
    mk: float
    k1: float
    g: float
'''

_SOLVE = """
    # M·deta = f, M symmetric positive definite: Cramer's rule with the cofactors
    c11 = m22 * m33 - m23 * m23
    c12 = m13 * m23 - m12 * m33
    c13 = m12 * m23 - m13 * m22
    c22 = m11 * m33 - m13 * m13
    c23 = m12 * m13 - m11 * m23
    c33 = m11 * m22 - m12 * m12
    det = m11 * c11 + m12 * c12 + m13 * c13
    deta1 = (c11 * f1 + c12 * f2 + c13 * f3) / det
    deta2 = (c12 * f1 + c22 * f2 + c23 * f3) / det
    deta3 = (c13 * f1 + c23 * f2 + c33 * f3) / det
"""


class _Printer(PythonCodePrinter):  # type: ignore[misc]
    """Python with ``math.`` functions; symbols by their code names."""

    def _print_Symbol(self, expr: sp.Symbol) -> str:
        return CODE_NAMES.get(expr.name, expr.name)


def _code(expr: sp.Expr) -> str:
    return str(_Printer({"standard": "python3", "fully_qualified_modules": True}).doprint(expr))


def _body(outputs: list[tuple[str, sp.Expr]]) -> tuple[list[str], set[str]]:
    """Lines computing ``outputs`` (name, expression) with common subexpressions ``w0, w1, ...``."""
    replacements, reduced = sp.cse(
        [e for _, e in outputs], symbols=sp.numbered_symbols("w"), order="canonical", optimizations="basic"
    )
    lines = [f"    {_code(sym)} = {_code(e)}" for sym, e in replacements]
    lines += [f"    {name} = {_code(e)}" for (name, _), e in zip(outputs, reduced, strict=True)]
    used = set().union(*(e.free_symbols for _, e in outputs))
    return lines, {sym.name for sym in used}


def _unpack(used: set[str]) -> list[str]:
    """Lines naming the state's entries (``_name`` where unused) and the parameters ``used``."""
    names = [n if n in used else f"_{n}" for n in STATE]
    lines = [f"    {', '.join(names)} = s"]
    lines += [f"    {CODE_NAMES.get(n, n)} = p.{n}" for n in PARAMETERS if n in used]
    return lines


def generate() -> str:
    """The source of ``fmu_src/mk_full_model.py``, formatted by ruff (deterministic)."""
    model = derive()
    m = model.mass
    entries = [(f"m{i + 1}{j + 1}", m[i, j]) for i in range(3) for j in range(i, 3)]
    forces = [(f"f{i + 1}", model.force[i]) for i in range(3)]
    out = [_HEADER.format(sympy=sp.__version__)]

    lines, used = _body(entries)
    out.append("\n\ndef mass_matrix(s: Sequence[float], p: FullRobot) -> Matrix3:")
    out.append('    """The symmetric mass matrix M(alpha) of ``M·deta = f`` [kg] (the paper\'s M is d²·M[:2, :2])."""')
    out += _unpack(used) + lines
    out.append("    return (m11, m12, m13), (m12, m22, m23), (m13, m23, m33)")

    lines, used = _body(forces)
    out.append("\n\ndef forces(s: Sequence[float], u1: float, u2: float, p: FullRobot) -> Vector3:")
    out.append('    """The right-hand side f of ``M·deta = f`` [N]: torques, friction, gravity, velocity terms."""')
    out += _unpack(used | {"u1", "u2"}) + lines
    out.append("    return f1, f2, f3")

    velocity = model.velocity
    kin = [("dx", velocity[0]), ("dy", velocity[1]), ("dphi1", velocity[2]), ("dphi2", velocity[3])]
    kin.append(("dalpha", velocity[4]))
    lines, used = _body([*entries, *forces, *kin])
    out.append("\n\ndef derivatives(s: Sequence[float], u1: float, u2: float, p: FullRobot) -> State:")
    out.append('    """The state derivative for torques ``u1, u2`` [N·m] on the wheels, relative to the body."""')
    out += _unpack(used | {"u1", "u2", "phi1", "phi2"})
    out.append("    theta = R / (2 * d) * (phi2 - phi1)")
    out += lines
    out.append(_SOLVE.rstrip("\n"))
    out.append("    return dx, dy, dphi1, dphi2, dalpha, deta1, deta2, deta3")

    for name, expr, doc in (
        ("kinetic_energy", model.kinetic, "Kinetic energy [J] of the wheels, the axle and the body."),
        ("potential_energy", model.potential, "Potential energy [J], mc·g·l·(1 − cos alpha): 0 hanging at rest."),
    ):
        lines, used = _body([("energy", expr)])
        out.append(f"\n\ndef {name}(s: Sequence[float], p: FullRobot) -> float:")
        out.append(f'    """{doc}"""')
        out += _unpack(used) + lines
        out.append("    return energy")
    out.append("\n\ndef energy(s: Sequence[float], p: FullRobot) -> float:")
    out.append('    """Total energy T + V [J]: constant without torques and friction."""')
    out.append("    return kinetic_energy(s, p) + potential_energy(s, p)")
    text = "\n".join(out) + "\n"
    return _format(text)


def _format(text: str) -> str:
    """``ruff format`` with the project's settings (the file's name picks up pyproject.toml)."""
    done = subprocess.run(
        [sys.executable, "-m", "ruff", "format", "--stdin-filename", str(OUTPUT), "-"],
        input=text,
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    return done.stdout


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--out", type=Path, default=OUTPUT, help=f"where to write (default: {OUTPUT})")
    args = parser.parse_args(argv)
    args.out.write_text(generate(), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
