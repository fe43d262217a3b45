/* Host timing of the estimator step of metacal's target bench: the entry points named on the
   command line (e.g. metacal_meta_adapt_fc_step and a variant), each called on the recorded
   inputs of bench_case.h (y, u_prev; the state chained from call to call, restarted from
   state0 every pass), passes interleaved, each pass timed in blocks of BLOCK calls (short
   enough that a pre-emption by other work spoils few blocks); prints per entry point the
   median, minimum and maximum over blocks of the time per call in ns. Built with the host
   compiler against the double library. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "metacal_gen.h"
#include "metacal_config.h"
#include "bench_case.h"

typedef int (*step_fn)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *, int);
#define MAX_FN 4
#define PASSES 41
#define BLOCK 25
#define NBLK ((BENCH_STEPS + BLOCK - 1) / BLOCK)
static casadi_real w[BENCH_W];
static casadi_int iw[BENCH_IW];
static const casadi_real *arg[BENCH_ARG];
static casadi_real *res[BENCH_RES];
static double ns[MAX_FN][PASSES * NBLK];
volatile casadi_real sink;

static double now_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return 1e9 * (double)t.tv_sec + (double)t.tv_nsec;
}
static int cmp(const void *a, const void *b) {
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

int main(void) {
  static casadi_real buf[2][BENCH_N_STATE];
  casadi_real *state, *next, *tmp, d_hat[3], valid = 1;
  step_fn fns[] = {BENCH_TIMED};
  const char *names[] = {BENCH_TIMED_NAMES};
  int n_fn = (int)(sizeof(fns) / sizeof(fns[0])), p, f, k;
  for (p = 0; p < PASSES; ++p) {
    for (f = 0; f < n_fn; ++f) {
      int v = (f + p) % n_fn;          /* rotate the order per pass */
      double t0 = 0;
      state = buf[0]; next = buf[1];
      memcpy(state, BENCH_PFX(state0), sizeof(buf[0]));
      for (k = 0; k < BENCH_STEPS; ++k) {
        if (k % BLOCK == 0) t0 = now_ns();
        arg[0] = state; arg[1] = bench_y[k]; arg[2] = bench_u_prev[k];
        arg[3] = BENCH_PFX(params); arg[4] = &valid;
        res[0] = next; res[1] = d_hat;
        if (fns[v](arg, res, iw, w, 0)) return 1;
        tmp = state; state = next; next = tmp;    /* the new state, without a copy */
        if (k % BLOCK == BLOCK - 1 || k == BENCH_STEPS - 1)
          ns[v][p * NBLK + k / BLOCK] = (now_ns() - t0) / (k % BLOCK + 1);
      }
      sink = d_hat[0];
    }
  }
  for (f = 0; f < n_fn; ++f) {
    qsort(ns[f], PASSES * NBLK, sizeof(double), cmp);
    printf("H %s %.4f %.4f %.4f\n", names[f], ns[f][PASSES * NBLK / 2], ns[f][0],
           ns[f][PASSES * NBLK - 1]);
  }
  return 0;
}
