"""C code for vehicles whose runner is C/C++: OSQP's generated solver for the exported QP,
the tick's affine data (q, l, u from state, reference or the reference ramp over the horizon,
and previous command, and the estimator), a tiny C runner with the reference generator, and the
gcc build line (no network, no cmake)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from ..errors import DataError, SettingError
from .atomic import atomic_path, make_folder, write_bytes

PREFIX = "payloadctl_"
BINARY = "payloadctl_runner"
OSQP_INFTY = 1e30  # OSQP's infinity (bounds beyond it are clamped)

RUNNER_C = r"""/* payloadctl C runner: the controller's first command from (state, reference, previous command).
 *
 *   payloadctl_command(x, r, u_prev, u_out)   one QP solve (warm-started from the last one); with a
 *                                             reference ramp (PC_REF_ACCEL > 0) the QP tracks the
 *                                             generator's ramp toward r, as the Python runner does
 *   payloadctl_update_state(x, y, u_prev)     the estimator step: x = A x + B (u - u_bar); x += L (y - C x)
 *   payloadctl_reset()                        forget the generator (its next value starts at the state's velocity)
 *
 * Built as a program it reads n + nr + nu numbers (state, reference, previous command) from
 * stdin, solves from a cold start (the first tick after a reset), and prints the commands [m/s^2], one per line.
 */
#include <stdio.h>
#include "osqp.h"
#include "payloadctl_workspace.h"
#include "controller_data.h"

static double clip(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

static void affine(double *out, const double *v0, const double *Mx, const double *Mr, int nr, const double *Mu,
                   int rows, const double *x, const double *r, const double *du) {
  for (int i = 0; i < rows; i++) {
    double s = 0.0;
    for (int j = 0; j < PC_N; j++) s += Mx[i * PC_N + j] * x[j];
    if (Mr) for (int j = 0; j < nr; j++) s += Mr[i * nr + j] * r[j];
    for (int j = 0; j < PC_NU; j++) s += Mu[i * PC_NU + j] * du[j];
    out[i] = v0[i] + s;
  }
}

/* the reference generator: r_k = g + clip(r - g, -a k ts, +a k ts), k = 1..N, from its value g
 * (the state's velocity, PC_CV x, on the first tick after a reset), which then advances to r_1 */
static double pc_generator[PC_NR];
static int pc_generator_set = 0;

void payloadctl_reset(void) { pc_generator_set = 0; }

static void ramp(const double *x, const double *r, double *trajectory) {
  if (!pc_generator_set) {
    for (int j = 0; j < PC_NR; j++) {
      double s = 0.0;
      for (int i = 0; i < PC_N; i++) s += PC_CV[j * PC_N + i] * x[i];
      pc_generator[j] = s;
    }
    pc_generator_set = 1;
  }
  for (int k = 1; k <= PC_HORIZON; k++) {
    double reach = PC_REF_ACCEL * PC_TS * k;
    for (int j = 0; j < PC_NR; j++)
      trajectory[(k - 1) * PC_NR + j] = pc_generator[j] + clip(r[j] - pc_generator[j], -reach, reach);
  }
  for (int j = 0; j < PC_NR; j++) pc_generator[j] = trajectory[j];
}

int payloadctl_command(const double *x, const double *r, const double *u_prev, double *u_out) {
  static double q[PC_NZ], l[PC_M], u[PC_M], shift[PC_M], trajectory[PC_HORIZON * PC_NR];
  double du[PC_NU];
  for (int j = 0; j < PC_NU; j++) du[j] = u_prev[j] - PC_U_BAR[j];
  if (PC_REF_ACCEL > 0) {
    ramp(x, r, trajectory);
    affine(q, PC_Q0, PC_QX, PC_QT, PC_HORIZON * PC_NR, PC_QU, PC_NZ, x, trajectory, du);
  } else {
    affine(q, PC_Q0, PC_QX, PC_QR, PC_NR, PC_QU, PC_NZ, x, r, du);
  }
  affine(shift, PC_ZERO_M, PC_BX, 0, 0, PC_BU, PC_M, x, r, du);
  for (int i = 0; i < PC_M; i++) { l[i] = PC_L0[i] + shift[i]; u[i] = PC_U0[i] + shift[i]; }
  osqp_update_data_vec(&payloadctl_solver, q, l, u);
  OSQPInt flag = osqp_solve(&payloadctl_solver);
  OSQPInt status = payloadctl_solver.info->status_val;
  if (flag || (status != OSQP_SOLVED && status != OSQP_SOLVED_INACCURATE && status != OSQP_MAX_ITER_REACHED))
    return 1;
  for (int j = 0; j < PC_NU; j++) {
    double v = payloadctl_solver.solution->x[j] + PC_U_BAR[j];
    v = clip(v, u_prev[j] - PC_RATE_STEP, u_prev[j] + PC_RATE_STEP);
    u_out[j] = clip(v, PC_ACCEL_MIN, PC_ACCEL_MAX);
  }
  return 0;
}

void payloadctl_update_state(double *x, const double *y, const double *u_prev) {
  double pred[PC_N], innov[PC_NY];
  for (int i = 0; i < PC_N; i++) {
    double s = 0.0;
    for (int j = 0; j < PC_N; j++) s += PC_A[i * PC_N + j] * x[j];
    for (int j = 0; j < PC_NU; j++) s += PC_B[i * PC_NU + j] * (u_prev[j] - PC_U_BAR[j]);
    pred[i] = s;
  }
  for (int i = 0; i < PC_NY; i++) {
    double s = 0.0;
    for (int j = 0; j < PC_N; j++) s += PC_C[i * PC_N + j] * pred[j];
    innov[i] = y[i] * PC_SCALE[i] - s;
  }
  for (int i = 0; i < PC_N; i++) {
    double s = pred[i];
    for (int j = 0; j < PC_NY; j++) s += PC_L[i * PC_NY + j] * innov[j];
    x[i] = s;
  }
}

#ifndef PAYLOADCTL_NO_MAIN
int main(void) {
  double x[PC_N], r[PC_NR], u_prev[PC_NU], cmd[PC_NU];
  for (int i = 0; i < PC_N; i++) if (scanf("%lf", &x[i]) != 1) return 2;
  for (int i = 0; i < PC_NR; i++) if (scanf("%lf", &r[i]) != 1) return 2;
  for (int i = 0; i < PC_NU; i++) if (scanf("%lf", &u_prev[i]) != 1) return 2;
  osqp_cold_start(&payloadctl_solver);
  if (payloadctl_command(x, r, u_prev, cmd)) { fprintf(stderr, "payloadctl_runner: QP solve failed\n"); return 1; }
  for (int j = 0; j < PC_NU; j++) printf("%.17g\n", cmd[j]);
  return 0;
}
#endif
"""


def build_command(folder: Path | str = ".") -> list[str]:
    """The gcc line that builds the runner in `folder` (relative paths)."""
    return ["gcc", "-O2", "-std=c99", "-I", "osqp/inc/public", "-I", "osqp/inc/private", "-I", "osqp",
            "-o", BINARY, "runner.c", "osqp/payloadctl_workspace.c"] + ["osqp/src/*.c"]


def _c_array(name: str, values) -> str:
    flat = np.nan_to_num(np.asarray(values, dtype=float).ravel(), posinf=OSQP_INFTY, neginf=-OSQP_INFTY)
    if flat.size == 0:
        flat = np.zeros(1)
    body = ",\n  ".join(", ".join(repr(float(v)) for v in flat[i : i + 6]) for i in range(0, flat.size, 6))
    return f"static const double {name}[{flat.size}] = {{\n  {body}\n}};\n"


#: the list of what a previous `emit` wrote into the folder (relative paths, one a line)
MARKER = ".payloadctl-codegen"
TOP_FILES = ("controller_data.h", "runner.c", "build.sh")


def _generated_before(folder: Path) -> set[str]:
    try:
        return set((folder / MARKER).read_text().split("\n")) - {""}
    except FileNotFoundError:
        return set()


def _refuse_foreign(folder: Path) -> None:
    """SettingError if replacing osqp/ or the top files would destroy anything `emit` did not write."""
    generated = _generated_before(folder)
    for name in TOP_FILES:
        if (folder / name).exists() and name not in generated:
            raise SettingError(f"{name} was not generated by payloadctl: refusing to replace it", str(folder))
    osqp_dir = folder / "osqp"
    if osqp_dir.exists():
        present = {p.relative_to(folder).as_posix() for p in osqp_dir.rglob("*") if not p.is_dir()}
        foreign = sorted(present - generated)
        if foreign or not osqp_dir.is_dir():
            raise SettingError(f"osqp/ holds files payloadctl did not generate ({', '.join(foreign[:3]) or 'osqp'}"
                             f"{', ...' if len(foreign) > 3 else ''}): refusing to replace it", str(folder))


def emit(runner, folder) -> list[str]:
    """Write the C sources for `runner`'s controller into `folder`; returns the build command.

    Only what a previous emit wrote there (listed in MARKER) is replaced; a foreign file in the
    way is refused (SettingError) before anything is written. Every file is written atomically."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise SettingError("codegen output exists and is not a folder", str(folder))
    make_folder(folder)
    _refuse_foreign(folder)
    with atomic_path(folder / "osqp", folder=True) as osqp_dir:
        try:
            runner.solver.codegen(str(osqp_dir), parameters="vectors", prefix=PREFIX, force_rewrite=True,
                                  include_codegen_src=True, compile=False)
        except shutil.Error as exc:  # the copy of OSQP's sources failed: a list of (source, target, why)
            problems = exc.args[0] if exc.args and isinstance(exc.args[0], list) else [("", "", str(exc))]
            raise DataError(f"cannot write OSQP's C sources: {problems[0][2]}", str(folder)) from None
        for extra in ("emosqp.c", "setup.py", "bindings.cpp", "CMakeLists.txt", "Makefile"):  # not used by our build
            (osqp_dir / extra).unlink(missing_ok=True)
        written = sorted(f"osqp/{p.relative_to(osqp_dir).as_posix()}" for p in osqp_dir.rglob("*") if not p.is_dir())
    qp = runner.qp
    n, nu, ny = runner.A.shape[0], runner.nu, len(runner.outputs)
    nr = len(runner.references)
    header = [
        "/* Generated by payloadctl export-mpc --codegen: the controller's data (row-major). */",
        "#ifndef PAYLOADCTL_CONTROLLER_DATA_H",
        "#define PAYLOADCTL_CONTROLLER_DATA_H",
        f"#define PC_N {n}", f"#define PC_NU {nu}", f"#define PC_NY {ny}", f"#define PC_NR {nr}",
        f"#define PC_NZ {qp.hessian.shape[0]}", f"#define PC_M {qp.A.shape[0]}",
        f"#define PC_TS {runner.ts!r}", f"#define PC_RATE_STEP {runner.rate_step!r}",
        f"#define PC_ACCEL_MIN {runner.accel_min!r}", f"#define PC_ACCEL_MAX {runner.accel_max!r}",
        f"#define PC_HORIZON {qp.horizon}", f"#define PC_REF_ACCEL {float(runner.reference_accel or 0.0)!r}", "",
        _c_array("PC_U_BAR", runner.u_bar), _c_array("PC_SCALE", runner.scale),
        _c_array("PC_Q0", qp.q0), _c_array("PC_QX", qp.q_x), _c_array("PC_QR", qp.q_r), _c_array("PC_QU", qp.q_u),
        _c_array("PC_QT", qp.q_trajectory), _c_array("PC_CV", runner.C[runner.velocity_outputs]),
        _c_array("PC_L0", qp.l0), _c_array("PC_U0", qp.u0), _c_array("PC_BX", qp.bound_x),
        _c_array("PC_BU", qp.bound_u), _c_array("PC_ZERO_M", np.zeros(qp.A.shape[0])),
        _c_array("PC_A", runner.A), _c_array("PC_B", runner.B), _c_array("PC_C", runner.C),
        _c_array("PC_L", runner.gain),
        "#endif",
    ]
    write_bytes(folder / "controller_data.h", ("\n".join(header) + "\n").encode())
    write_bytes(folder / "runner.c", RUNNER_C.encode())
    command = build_command()
    write_bytes(folder / "build.sh", ("#!/bin/sh\n# Build the C runner (gcc only; no cmake, no network).\n"
                                      f'cd "$(dirname "$0")" && {" ".join(command)} -lm\n').encode(), mode=0o755)
    write_bytes(folder / MARKER, "\n".join(sorted(written + list(TOP_FILES))).encode() + b"\n")
    return command + ["-lm"]
