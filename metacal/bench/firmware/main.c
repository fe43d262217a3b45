/* metacal's target bench: the single-precision library (estimator, MPC step, DFBC) in a
   closed loop on recorded inputs (bench_case.h, written by metacal.bench.target), on an
   emulated Cortex-M. Per control step k, in this order:
     estimator: state <- step_checked(state, y_k, u_prev_k, params, 1) -> d_hat
                (and the unchecked step on the same inputs, for its instruction count);
     MPC:       (u0, X, U) <- mpc_step(x_k, X, U, REF_k, d_hat, k > 0); X, U kept on success;
     DFBC:      dfbc_outer(x_k, ref_k, d_hat, previous outer outputs) -> thrust, R_des,
                omega_ff, ok; dfbc_inner(x_k, thrust, R_des, omega_ff, ctrl_state,
                u_prev_k) -> u, ctrl_state, saturated, ok.
   Output on the semihosting console, one line per record, floats as their IEEE-754 bits
   in hex (exact):
     "C <empty> <spin>"        timer ticks of an empty interval and of SPIN_ITER loop
                               iterations of 2 instructions (the calibration);
     "O k s_est s_mpc <hex>*"  return codes and the outputs d_hat (3), u0 (4), thrust,
                               R_des (9), omega_ff (3), ok_outer, u (4), saturated, ok_inner;
     "T k <ticks>*"            ticks of step_checked, step, mpc_step, dfbc_outer, dfbc_inner.
   Timer: CMSDK APB timer 0 (0x40000000), 32-bit down-counter at the board clock; under
   QEMU -icount the clock advances by a fixed time per executed instruction. */
#include <stdint.h>
#include <string.h>
#include "metacal_gen.h"
#include "metacal_config.h"
#include "bench_case.h"
#include "semihost.h"

#define TIMER_CTRL (*(volatile uint32_t *)0x40000000)
#define TIMER_VALUE (*(volatile uint32_t *)0x40000004)
#define TIMER_RELOAD (*(volatile uint32_t *)0x40000008)
#define SPIN_ITER 100000u

static casadi_real w[BENCH_W];
static casadi_int iw[BENCH_IW];
static const casadi_real *arg[BENCH_ARG];
static casadi_real *res[BENCH_RES];
static char line[1024];
static int pos;

static inline uint32_t now(void) { return TIMER_VALUE; }
static void put(const char *s) { while (*s && pos < (int)sizeof(line) - 2) line[pos++] = *s++; }
static void put_u(uint32_t v) {
  char b[12];
  int n = 0;
  do { b[n++] = (char)('0' + v % 10); v /= 10; } while (v);
  while (n) { line[pos++] = b[--n]; }
}
static void put_hex(const casadi_real *v, int n) {
  static const char hex[] = "0123456789abcdef";
  int i, j;
  for (i = 0; i < n; ++i) {
    uint32_t bits;
    memcpy(&bits, &v[i], 4);
    line[pos++] = ' ';
    for (j = 7; j >= 0; --j) line[pos++] = hex[(bits >> (4 * j)) & 0xF];
  }
}
static void flush(void) { line[pos++] = '\n'; line[pos] = 0; sh_puts(line); pos = 0; }
static void spin(uint32_t n) { __asm volatile("1: subs %0, %0, #1\n bne 1b" : "+r"(n) :: "cc"); }

int main(void) {
  static casadi_real state[BENCH_N_STATE], next[BENCH_N_STATE], scratch[BENCH_N_STATE];
  static casadi_real X[13 * BENCH_NODES], U[4 * (BENCH_NODES - 1)];
  static casadi_real Xn[13 * BENCH_NODES], Un[4 * (BENCH_NODES - 1)];
  casadi_real d_hat[3], d_scr[3], u0[4], valid = 1, shift;
  casadi_real thrust = BENCH_THRUST0, R_des[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, omega_ff[3] = {0};
  casadi_real thrust_n, R_n[9], omega_n[3], ok_o, u[4], ctrl[6] = {0}, ctrl_n[6], sat, ok_i;
  uint32_t t0, t[5], k;
  int s_est, s_mpc, s;

  TIMER_RELOAD = 0xFFFFFFFFu;
  TIMER_VALUE = 0xFFFFFFFFu;
  TIMER_CTRL = 1u;
  t0 = now(); t[0] = now();
  t[1] = now(); spin(SPIN_ITER); t[2] = now();
  put("C "); put_u(t0 - t[0]); put(" "); put_u(t[1] - t[2]); flush();

  memcpy(state, BENCH_PFX(state0), sizeof(state));
  memcpy(X, bench_X0, sizeof(X));
  memcpy(U, bench_U0, sizeof(U));
  for (k = 0; k < BENCH_STEPS; ++k) {
    const casadi_real *ref = bench_ref[k];
    arg[0] = state; arg[1] = bench_y[k]; arg[2] = bench_u_prev[k];
    arg[3] = BENCH_PFX(params); arg[4] = &valid;
    res[0] = next; res[1] = d_hat;
    t0 = now(); s_est = BENCH_PFX(step_checked)(arg, res, iw, w, 0); t[0] = t0 - now();
    res[0] = scratch; res[1] = d_scr;
    t0 = now(); s = BENCH_PFX(step)(arg, res, iw, w, 0); t[1] = t0 - now();
    if (s) s_est |= 2;
    memcpy(state, next, sizeof(state));

    shift = k > 0 ? 1 : 0;
    arg[0] = bench_x[k]; arg[1] = X; arg[2] = U; arg[3] = ref; arg[4] = d_hat; arg[5] = &shift;
    res[0] = u0; res[1] = Xn; res[2] = Un;
    t0 = now(); s_mpc = BENCH_PFX(mpc_step)(arg, res, iw, w, 0); t[2] = t0 - now();
    if (s_mpc == 0) { memcpy(X, Xn, sizeof(X)); memcpy(U, Un, sizeof(U)); }
    else { memcpy(u0, U, sizeof(u0)); }

    /* the reference at the first node: p, v, a, j (3 each), yaw, yaw_rate */
    arg[0] = bench_x[k]; arg[1] = ref; arg[2] = ref + 3; arg[3] = ref + 6; arg[4] = ref + 9;
    arg[5] = ref + 12; arg[6] = ref + 13; arg[7] = d_hat; arg[8] = &thrust; arg[9] = R_des;
    arg[10] = omega_ff;
    res[0] = &thrust_n; res[1] = R_n; res[2] = omega_n; res[3] = &ok_o;
    t0 = now(); s = BENCH_PFX(dfbc_outer)(arg, res, iw, w, 0); t[3] = t0 - now();
    if (s) s_est |= 4;
    thrust = thrust_n; memcpy(R_des, R_n, sizeof(R_des)); memcpy(omega_ff, omega_n, sizeof(omega_ff));

    arg[0] = bench_x[k]; arg[1] = &thrust; arg[2] = R_des; arg[3] = omega_ff; arg[4] = ctrl;
    arg[5] = bench_u_prev[k];
    res[0] = u; res[1] = ctrl_n; res[2] = &sat; res[3] = &ok_i;
    t0 = now(); s = BENCH_PFX(dfbc_inner)(arg, res, iw, w, 0); t[4] = t0 - now();
    if (s) s_est |= 8;
    memcpy(ctrl, ctrl_n, sizeof(ctrl));

    put("O "); put_u(k); put(" "); put_u((uint32_t)s_est); put(" "); put_u((uint32_t)s_mpc);
    put_hex(d_hat, 3); put_hex(u0, 4); put_hex(&thrust, 1); put_hex(R_des, 9);
    put_hex(omega_ff, 3); put_hex(&ok_o, 1); put_hex(u, 4); put_hex(&sat, 1); put_hex(&ok_i, 1);
    flush();
    put("T "); put_u(k);
    for (s = 0; s < 5; ++s) { put(" "); put_u(t[s]); }
    flush();
  }
  return 0;
}
