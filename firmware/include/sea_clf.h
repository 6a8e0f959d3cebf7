/* RES-CLF QP torque controller (closed form of eq. (36)) with saturation, and the rate estimator.
 * float32 throughout the per-tick path (an MCU with a single-precision FPU); the constants are
 * computed once, in double, when the parameters change. Same arithmetic, in the same order, as
 * bench/control/resclf.py and bench/control/estimator.py. Pure: no I/O, no allocation. */
#ifndef SEA_CLF_H
#define SEA_CLF_H

#include <stdint.h>

/* Unsaturated torques of this magnitude (N m) or more are degenerate (bench/control/resclf.py). */
#define SEA_TAU_QP_LIMIT 1e12f

typedef struct {
    float p11, p12, p22; /* P_eps */
    float ge;            /* gamma / eps */
    float k, kj, kjb;    /* k, k/J, k b/J */
    float tau_max;       /* > 0; +inf: no bound */
} sea_clf_t;

typedef struct {
    float tau_m, tau_qp, V, psi0, psi1, e, e_dot;
    uint8_t active, saturated;
} sea_clf_result_t;

/* CARE (17) for the double integrator, closed form: P = [[p11, p12], [p12, p22]] and
 * gamma = lambda_min(Q) / lambda_max(P). Returns 0, or -1 if Q is not positive definite or P is not. */
int sea_care(double q11, double q12, double q22, double P[3], double *gamma);

/* Set up the controller; returns 0, or -1 when Q is rejected (the controller is then unchanged). */
int sea_clf_init(sea_clf_t *c, double J, double b, double k, double eps, double tau_max,
                 double q11, double q12, double q22);

void sea_clf_solve(const sea_clf_t *c, float theta_delta, float theta_delta_dot, float tau_d,
                   float tau_d_dot, float tau_d_ddot, sea_clf_result_t *r);

/* Baseline torque loops (bench/control/baseline.py): PD on the torque error with model-inverse
 * feedforward, and PD + disturbance observer (nominal-model inverse, Q = 1/(tau_q s + 1)^2). Same
 * arithmetic, in the same order, in float32. The result reuses sea_clf_result_t: tau_qp is the
 * unsaturated command, V the squared torque error, psi0 = psi1 = 0, active always 1. */
typedef struct {
    float k, bk, jk, kp, kd, tau_max;
    uint8_t dob;
    float alpha, c1, c2;      /* Q-filter stage gain; (b/k) wq and (J/k) wq^2 */
    float ys0, ys1, yu0, yu1; /* cascades on tau_s and on the command sent */
    float u_prev, d_hat;
} sea_pd_t;

/* 0, or -1 for an invalid parameter (the loop is then unchanged); dob: 1 for pd_dob. */
int sea_pd_init(sea_pd_t *p, double J, double b, double k, double kp, double kd, double tau_max, int dob,
                double cutoff_hz, double dt_s);
void sea_pd_solve(sea_pd_t *p, float theta_delta, float theta_delta_dot, float tau_d, float tau_d_dot,
                  float tau_d_ddot, sea_clf_result_t *r);
/* The command the driver sent this tick (the observer's input for the next one). */
void sea_pd_applied(sea_pd_t *p, float tau_m);

typedef struct {
    float alpha, inv_dt, pole;
    float prev, rate;
    uint8_t has_prev, plain;
} sea_rate_t;

void sea_rate_init(sea_rate_t *r, double dt_s, double cutoff_hz);
float sea_rate_update(sea_rate_t *r, float theta, uint32_t steps);

/* Spring deflection (rad) from two absolute encoder readings, wrapped to [-cpr/2, cpr/2). */
float sea_theta_delta(uint32_t motor_counts, uint32_t joint_counts, uint32_t counts_per_rev);

#endif
