"""A small builder of CasADi SX nonlinear programs, solved by IPOPT through ``nlpsol``.

SX expression graphs evaluate much faster than Opti's MX ones for problems made of many small
scalar constraints, as the planner's are (measured 0.016 s against 0.17 s a solve). Decision
variables and parameters are declared in blocks; initial values are given by block (by index,
never by matching names); every constraint row is tagged with its family and where it applies,
inequalities and equalities alike, so that margins and failure messages can name them.

The program is built once (:meth:`NLP.compile`) and solved many times with new parameter values,
initial points and multipliers (:meth:`Compiled.solve`).

Units: a block of variables or a family of rows may be declared with a ``unit`` (a length, a
squared length, ...). IPOPT then sees the variable divided by its unit and the row divided by
its unit, so that the program it solves is the same, of order one, whatever units the mission is
written in (IPOPT's tolerances are absolute on the scaled program); everything read back (values,
rows, the objective) is in the mission's units.
"""

import time
from dataclasses import dataclass

import numpy as np

__all__ = ["NLP", "Compiled", "STATUSES", "status_of"]

#: The vocabulary of a solve's status, with the IPOPT return statuses each one covers.
STATUSES = {
    "optimal": ("Solve_Succeeded",),
    "inaccurate": ("Solved_To_Acceptable_Level",),
    "infeasible": ("Infeasible_Problem_Detected", "Local_Infeasibility", "Restoration_Failed"),
    "iteration_limit": ("Maximum_Iterations_Exceeded", "Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded"),
    "failed": (),
}


def status_of(ipopt_status):
    """One word of :data:`STATUSES` for an IPOPT return status."""
    for ours, theirs in STATUSES.items():
        if ipopt_status in theirs:
            return ours
    return "failed"


@dataclass
class Block:
    """A block of variables or parameters: its symbol and its slice of the flat vector."""

    sym: object
    start: int
    stop: int
    shape: tuple
    unit: float = 1.0

    def flat(self, value):
        """``value`` (in the mission's units) laid out as this block's part of the flat vector
        (column-major, as ``vec``; divided by the block's unit)."""
        value = np.asarray(value, dtype=float)
        n = self.stop - self.start
        if value.size == n:
            out = value.reshape(self.shape, order="F" if value.shape == self.shape else "C").ravel(order="F")
        elif value.size == 1:
            out = np.full(n, float(value.ravel()[0]))
        else:
            raise ValueError(f"a value of shape {value.shape} for a block of shape {self.shape}")
        return out if self.unit == 1.0 else out / self.unit

    def read(self, flat):
        """This block's values, shaped and in the mission's units, from a flat vector."""
        out = np.asarray(flat[self.start:self.stop]).reshape(self.shape, order="F")
        return out if self.unit == 1.0 else out * self.unit


@dataclass
class Tag:
    family: str
    where: object
    start: int
    stop: int
    equality: bool
    unit: float = 1.0


class NLP:
    """Builder: ``var`` / ``param`` blocks, ``geq`` / ``eq`` rows, then :meth:`compile`."""

    def __init__(self):
        import casadi as ca

        self.ca = ca
        self._x, self._p, self._g = [], [], []
        self.lbx, self.ubx, self.x0 = [], [], []
        self.tags = []
        self.nx = self.np = self.ng = 0
        self.blocks = {}
        self.params = {}

    def var(self, name, n, m=1, lb=-np.inf, ub=np.inf, unit=1.0):
        """A (n, m) block of decision variables with bounds (in the mission's units); IPOPT sees
        them divided by ``unit``. Returns the variables in the mission's units."""
        unit = float(unit)
        sym = self.ca.SX.sym(name, n, m)
        block = Block(sym, self.nx, self.nx + n * m, (n, m), unit)
        self._x.append(self.ca.vec(sym))
        self.lbx.append(np.full(n * m, lb / unit, dtype=float))
        self.ubx.append(np.full(n * m, ub / unit, dtype=float))
        self.x0.append(np.zeros(n * m))
        self.nx += n * m
        self.blocks[name] = block
        return sym if unit == 1.0 else unit * sym

    def param(self, name, n, m=1):
        """A (n, m) block of parameters: values given at each solve, no rebuild."""
        sym = self.ca.SX.sym(name, n, m)
        self.params[name] = Block(sym, self.np, self.np + n * m, (n, m))
        self._p.append(self.ca.vec(sym))
        self.np += n * m
        return sym

    def param_of(self, name, sym):
        """A parameter block made of symbols created elsewhere (a column of SX symbols)."""
        sym = self.ca.vec(sym)
        if not sym.is_valid_input():
            raise ValueError(f"parameter block {name!r} must be made of plain symbols")
        self.params[name] = Block(sym, self.np, self.np + sym.numel(), (sym.numel(), 1))
        self._p.append(sym)
        self.np += sym.numel()
        return sym

    def _rows(self, expr, family, where, equality, unit):
        e = self.ca.vec(self.ca.SX(expr))
        n = e.numel()
        if n == 0:
            return
        unit = float(unit)
        self._g.append(e if unit == 1.0 else e / unit)
        self.tags.append(Tag(family, where, self.ng, self.ng + n, equality, unit))
        self.ng += n

    def geq(self, expr, family, where, unit=1.0):
        """Rows ``expr >= 0``, tagged; ``unit``: the rows' unit (IPOPT sees ``expr / unit``)."""
        self._rows(expr, family, where, False, unit)

    def eq(self, expr, family, where, unit=1.0):
        """Rows ``expr == 0``, tagged (write ``a - b`` for ``a == b``; b may be a parameter)."""
        self._rows(expr, family, where, True, unit)

    def knot_rows(self, block, specs):
        """Rows laid out column by column: ``block`` (r, n) holds in column j the rows of
        instance j (a knot or an interval), as a loop over j of :meth:`geq` / :meth:`eq` calls
        would lay them out, in one CasADi operation instead of several per instance.

        ``specs``: the row groups of a column, in order, as ``(rows, family, equality, unit,
        where)`` with ``where(j)`` the group's tag in column j; they must add up to r rows."""
        ca = self.ca
        block = ca.SX(block)
        if sum(spec[0] for spec in specs) != block.size1():
            raise ValueError(f"specs describe {sum(spec[0] for spec in specs)} rows; the block has {block.size1()}")
        parts, r0 = [], 0
        for rows, _, _, unit, _ in specs:
            part = block[r0:r0 + rows, :]
            parts.append(part if float(unit) == 1.0 else part / float(unit))
            r0 += rows
        self._g.append(ca.vec(ca.vertcat(*parts)))
        for j in range(block.size2()):
            for rows, family, equality, unit, where in specs:
                self.tags.append(Tag(family, where(j), self.ng, self.ng + rows, equality, float(unit)))
                self.ng += rows

    def row_units(self):
        """Each row's unit (ng,)."""
        u = np.ones(self.ng)
        for tag in self.tags:
            u[tag.start:tag.stop] = tag.unit
        return u

    def compile(self, objective, ipopt_options, *, progress=False, objective_unit=1.0, cold_options=None):
        """Build the IPOPT solver once; returns a :class:`Compiled`. With ``progress`` an
        iteration callback is attached, whose reporting function can be set per solve. IPOPT
        sees ``objective / objective_unit``. With ``cold_options`` (IPOPT options on top of
        ``ipopt_options``) a second solver, on the same derivative functions (a few ms, no
        second build), takes the solves asked to be cold (:meth:`Compiled.solve`)."""
        ca = self.ca
        t0 = time.perf_counter()
        X = ca.vertcat(*self._x)
        P = ca.vertcat(*self._p) if self._p else ca.SX(0, 1)
        G = ca.vertcat(*self._g) if self._g else ca.SX(0, 1)
        objective_unit = float(objective_unit)
        # no multipliers of the parameters: nothing reads them, and the gradient of the
        # Lagrangian with respect to 10^4 parameters was a quarter of nlpsol's build time
        options = {"print_time": False, "ipopt": ipopt_options, "calc_lam_p": False, "no_nlp_grad": True}
        callback = None
        if progress:
            callback = _Progress(objective_unit)
            options["iteration_callback"] = callback
        f = objective if objective_unit == 1.0 else objective / objective_unit
        problem = {"x": X, "p": P, "f": f, "g": G}
        solver = ca.nlpsol("groupplan", "ipopt", problem, options)
        cold = None
        if cold_options:
            shared = {name: solver.get_function(f"nlp_{name}") for name in ("grad_f", "jac_g")}
            if ipopt_options.get("hessian_approximation", "exact") == "exact":  # else IPOPT has no Hessian
                shared["hess_lag"] = solver.get_function("nlp_hess_l")
            cold = ca.nlpsol("groupplan_cold", "ipopt", problem,
                             {**options, **shared, "ipopt": {**ipopt_options, **cold_options}})
        lbg = np.zeros(self.ng)
        ubg = np.full(self.ng, np.inf)
        for tag in self.tags:
            if tag.equality:
                ubg[tag.start:tag.stop] = 0.0
        return Compiled(nlp=self, solver=solver, X=X, P=P, G=G, objective=objective, lbg=lbg, ubg=ubg,
                        lbx=np.concatenate(self.lbx) if self.lbx else np.zeros(0),
                        ubx=np.concatenate(self.ubx) if self.ubx else np.zeros(0),
                        build_time=time.perf_counter() - t0, callback=callback, objective_unit=objective_unit,
                        row_units=self.row_units(), cold_solver=cold)


def _progress_class():
    import casadi as ca

    class Progress(ca.Callback):
        """IPOPT's iteration callback: counts iterations and hands (iteration, objective) to a
        reporting function (set per solve; None: silent)."""

        def __init__(self, unit):
            ca.Callback.__init__(self)
            self.unit = unit
            self.report, self.count, self.error = None, 0, None
            self.construct("groupplan_progress", {})

        def get_n_in(self):
            return ca.nlpsol_n_out()

        def get_n_out(self):
            return 1

        def get_name_in(self, i):
            return ca.nlpsol_out(i)

        def get_name_out(self, i):
            return "ret"

        def get_sparsity_in(self, i):
            # only the objective: the inputs left empty are not handed over (with x, g and every
            # multiplier, 10^4 of them for the parameters, a s_bend solve took ~10 ms longer,
            # as long as without a callback at all)
            return ca.Sparsity.scalar() if ca.nlpsol_out(i) == "f" else ca.Sparsity(0, 0)

        def eval(self, arg):
            self.count += 1
            if self.report is not None:
                try:
                    self.report(self.count, float(arg[ca.nlpsol_out().index("f")]) * self.unit)
                except Exception as exc:  # noqa: BLE001 - the caller's: kept, IPOPT stopped, raised after
                    self.error = exc
                    return [1]  # a non-zero return asks IPOPT to stop
            return [0]

    return Progress


def _Progress(unit=1.0):
    return _progress_class()(unit)


@dataclass
class Solution:
    x: np.ndarray
    g: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray
    f: float
    ipopt_status: str
    status: str
    iterations: int
    solve_time: float


@dataclass
class Compiled:
    """A built program: solve it with new parameters and initial values."""

    nlp: NLP
    solver: object
    X: object
    P: object
    G: object
    objective: object
    lbg: np.ndarray
    ubg: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    build_time: float
    callback: object = None
    objective_unit: float = 1.0
    row_units: np.ndarray = None
    cold_solver: object = None

    def pack_params(self, values):
        """Flat parameter vector from ``{name: value}`` (every block required)."""
        p = np.zeros(self.nlp.np)
        missing = set(self.nlp.params) - set(values)
        if missing:
            raise KeyError(f"parameters without a value: {sorted(missing)}")
        for name, block in self.nlp.params.items():
            p[block.start:block.stop] = block.flat(values[name])
        return p

    def initial(self, values):
        """Flat initial point: the builder's zeros, overwritten block by block from ``{name: value}``."""
        x0 = np.concatenate(self.nlp.x0) if self.nlp.x0 else np.zeros(0)
        for name, value in values.items():
            block = self.nlp.blocks[name]
            x0[block.start:block.stop] = block.flat(value)
        return np.clip(x0, self.lbx, self.ubx)

    def solve(self, x0, p, *, lam_g0=None, lam_x0=None, progress=None, cold=False, box=None):
        """Solve from x0 with parameters p (and multipliers, for a warm start); ``progress`` is
        called as ``progress(iteration, objective)`` if the program was compiled with progress.
        With ``cold`` the solver of the ``cold_options`` (if compiled with them) solves. ``box``:
        ``(lbx, ubx)`` for this solve instead of the program's own variable bounds."""
        if self.callback is not None:
            self.callback.report, self.callback.count, self.callback.error = progress, 0, None
        lbx, ubx = (self.lbx, self.ubx) if box is None else box
        args = dict(x0=x0, p=p, lbg=self.lbg, ubg=self.ubg, lbx=lbx, ubx=ubx)
        if lam_g0 is not None:
            args["lam_g0"] = lam_g0
        if lam_x0 is not None:
            args["lam_x0"] = lam_x0
        solver = self.cold_solver if cold and self.cold_solver is not None else self.solver
        t0 = time.perf_counter()
        res = solver(**args)
        solve_time = time.perf_counter() - t0
        if self.callback is not None and self.callback.error is not None:  # the progress function's own error
            error, self.callback.error = self.callback.error, None
            raise error
        stats = solver.stats()
        ipopt_status = stats.get("return_status", "unknown")
        g = np.asarray(res["g"]).ravel()
        # x and the multipliers as IPOPT sees them (read x through the blocks); rows and the
        # objective in the mission's units
        return Solution(x=np.asarray(res["x"]).ravel(), g=g if self.row_units is None else g * self.row_units,
                        lam_g=np.asarray(res["lam_g"]).ravel(), lam_x=np.asarray(res["lam_x"]).ravel(),
                        f=float(res["f"]) * self.objective_unit, ipopt_status=ipopt_status, status=status_of(ipopt_status),
                        iterations=int(stats.get("iter_count", -1)), solve_time=solve_time)

    def families(self, g):
        """Slack (inequalities) and residual (equalities, as minus |residual|) of every row at g,
        grouped by family: ``{family: (values, wheres)}``; > 0 satisfied."""
        out = {}
        for tag in self.nlp.tags:
            vals = g[tag.start:tag.stop]
            vals = -np.abs(vals) if tag.equality else vals
            v, w = out.setdefault(tag.family, ([], []))
            v.extend(vals.tolist())
            w.extend([tag.where] * (tag.stop - tag.start))
        return {k: (np.asarray(v), w) for k, (v, w) in out.items()}
