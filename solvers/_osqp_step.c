/* One OSQP solve of a softctl.solvers.ParametricQP, in one call from Python: the problem's data
 * evaluated at theta (its CasADi data function, generated as C: softctl_data), the test of the
 * common case (every number finite and within max_magnitude, no lower bound above its upper),
 * the data vectors and (when they changed) the matrices sent to OSQP's generated solver, the
 * solve, and the check of its answer against the constraints. Compiled by
 * softctl.solvers._osqp_compiled with the solver OSQP generated for the problem
 * (osqp.OSQP.codegen, embedded mode 2) and softctl_problem.h, which that module writes: the
 * sizes, offsets and A's sparsity. The data function is a library of its own (one per problem's
 * expressions, where this one serves every problem of its sparsity), bound by its address.
 * Compiled with hidden visibility (OSQP's small functions inlined): what Python calls is marked
 * SQ_EXPORT. */
#include <math.h>
#include <string.h>
#include <time.h>
#include "osqp.h"
#include "softctl_problem.h"   /* SQ_SOLVER, SQ_N, SQ_M, SQ_NP, SQ_NA, SQ_OFF_*, SQ_RHO, sq_A_p, sq_A_i */

#define SQ_EXPORT __attribute__((visibility("default")))

extern OSQPSolver SQ_SOLVER;
/* CasADi's generated data function, theta -> (values, [max |value|, sum of values, max(l - u)]),
 * with its arguments, results and work arrays (their sizes CasADi's, allocated by Python) */
typedef int (*data_function)(const double **arg, double **res, long long int *iw, double *w, int mem);

static double *values;         /* ParametricQP's data buffer: Px, Hx, q, Ax, l, u */
static double *out;            /* x (n), then status_val, run_time, iterations, x_max, smallest, error,
                                  fast (1: solved, x finite and within the constraints) */
static double *stats;          /* the data function's second output (3) */
static double limit;           /* ParametricQP.max_magnitude */
static data_function data;     /* NULL: only softctl_solve */
static const double **data_arg;   /* theta, ...: ParametricQP's theta buffer first */
static double **data_res;      /* values, stats, ... */
static long long int *data_iw;
static double *data_w;
static double last_P[SQ_NP > 0 ? SQ_NP : 1], last_A[SQ_NA > 0 ? SQ_NA : 1];
static double l_osqp[SQ_M > 0 ? SQ_M : 1], u_osqp[SQ_M > 0 ? SQ_M : 1];
static int fresh = 1;          /* the next solve starts cold: x = y = 0, rho as set up, matrices sent */

SQ_EXPORT void softctl_bind(double *values_buffer, double *out_buffer, double *stats_buffer,
                            double max_magnitude, data_function function, const double **arg,
                            double **res, long long int *iw, double *w) {
    values = values_buffer;
    out = out_buffer;
    stats = stats_buffer;
    limit = max_magnitude;
    data = function;
    data_arg = arg;
    data_res = res;
    data_iw = iw;
    data_w = w;
    fresh = 1;
}

SQ_EXPORT void softctl_reset(void) { fresh = 1; }

SQ_EXPORT const char *softctl_status(void) { return SQ_SOLVER.info->status; }

/* The check of softctl.solvers.qp (its _check): |x|_inf, inf if an entry is not finite, and the
 * smallest of (A x) - l and u - (A x), NaN if one is NaN (comparisons: NaN <= inf is false). */
static void check(const double *x, const double *Ax, const double *l, const double *u) {
    double x_max = 0.0, smallest = INFINITY, c[SQ_M > 0 ? SQ_M : 1];
    int finite = 1, number = 1;
    for (int j = 0; j < SQ_N; j++) {
        double a = fabs(x[j]);
        if (!(a < INFINITY)) finite = 0;
        else if (a > x_max) x_max = a;
    }
    for (int i = 0; i < SQ_M; i++) c[i] = 0.0;
    for (int j = 0; j < SQ_N; j++)
        for (int k = sq_A_p[j]; k < sq_A_p[j + 1]; k++) c[sq_A_i[k]] += Ax[k] * x[j];
    for (int i = 0; i < SQ_M; i++) {
        double low = c[i] - l[i], high = u[i] - c[i];
        if (!(low <= INFINITY) || !(high <= INFINITY)) number = 0;
        if (low < smallest) smallest = low;
        if (high < smallest) smallest = high;
    }
    out[SQ_N + 3] = finite ? x_max : INFINITY;
    out[SQ_N + 4] = SQ_M == 0 ? 0.0 : (number ? smallest : NAN);
}

/* 0: solved or not (out's status_val says); otherwise OSQP refused an update (out's error). */
SQ_EXPORT int softctl_solve(void) {
    const double *Px = values + SQ_OFF_PX, *q = values + SQ_OFF_Q, *Ax = values + SQ_OFF_AX;
    const double *l = values + SQ_OFF_L, *u = values + SQ_OFF_U;
    OSQPInt error;
    struct timespec start, end;
    clock_gettime(CLOCK_MONOTONIC, &start);   /* the solver's time: the updates and the solve */
    for (int i = 0; i < SQ_M; i++) {      /* to OSQP's own infinity */
        l_osqp[i] = l[i] < -OSQP_INFTY ? -OSQP_INFTY : l[i];
        u_osqp[i] = u[i] > OSQP_INFTY ? OSQP_INFTY : u[i];
    }
    out[SQ_N + 5] = 0.0;
    error = osqp_update_data_vec(&SQ_SOLVER, q, l_osqp, u_osqp);
    if (!error && fresh) {       /* as a new setup: x = y = 0, rho as set up */
        osqp_cold_start(&SQ_SOLVER);
        error = osqp_update_rho(&SQ_SOLVER, SQ_RHO);
    }
    if (!error) {
        /* compared as bytes, as the Python path compares them: a new P or A costs a refactorisation */
        int new_P = fresh || memcmp(Px, last_P, sizeof(double) * SQ_NP) != 0;
        int new_A = fresh || memcmp(Ax, last_A, sizeof(double) * SQ_NA) != 0;
        if (new_P || new_A)
            error = osqp_update_data_mat(&SQ_SOLVER, new_P ? Px : OSQP_NULL, OSQP_NULL, SQ_NP,
                                         new_A ? Ax : OSQP_NULL, OSQP_NULL, SQ_NA);
    }
    if (error) {
        fresh = 1;
        out[SQ_N + 5] = (double)error;
        return 1;
    }
    memcpy(last_P, Px, sizeof(double) * SQ_NP);
    memcpy(last_A, Ax, sizeof(double) * SQ_NA);
    fresh = 0;
    osqp_solve(&SQ_SOLVER);
    clock_gettime(CLOCK_MONOTONIC, &end);
    memcpy(out, SQ_SOLVER.solution->x, sizeof(double) * SQ_N);
    out[SQ_N] = (double)SQ_SOLVER.info->status_val;
    out[SQ_N + 1] = (double)(end.tv_sec - start.tv_sec) + 1e-9 * (double)(end.tv_nsec - start.tv_nsec);
    out[SQ_N + 2] = (double)SQ_SOLVER.info->iter;
    check(out, Ax, l, u);
    return 0;
}

/* The data at theta, then, in the common case, softctl_solve: 2 where the data is not the common
 * case (nothing solved: ParametricQP's Python decides, from the data in its buffer), else
 * softctl_solve's answer, with out's fast set where ParametricQP.solve would call the solve a
 * success: a solved status, x finite, no constraint violated beyond 1e-6 (1 + |x|_inf) (the
 * same comparisons, in the same order, as its _violation). */
SQ_EXPORT int softctl_solve_theta(void) {
    if (data == NULL || data(data_arg, data_res, data_iw, data_w, 0)) return 2;
    if (!(stats[0] <= limit && isfinite(stats[1])) || stats[2] > 0) return 2;
    if (softctl_solve()) return 1;
    {
        int status = (int)out[SQ_N];
        double x_max = out[SQ_N + 3], excess = -out[SQ_N + 4] - 1e-6 * (1.0 + x_max);
        out[SQ_N + 6] = (status == OSQP_SOLVED || status == OSQP_SOLVED_INACCURATE)
                        && x_max < INFINITY && !(excess > 0) ? 1.0 : 0.0;
    }
    return 0;
}
