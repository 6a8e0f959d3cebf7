/* RES-CLF QP (eq. (36)) with saturation, the degenerate-case rule and the rate estimator, in float32.
 * See include/sea_clf.h and bench/control/resclf.py (the derivation and the degenerate-case rule). */
#include "sea_clf.h"

#include <math.h>

int sea_care(double q11, double q12, double q22, double P[3], double *gamma)
{
    /* F^T P + P F - P G G^T P + Q = 0 with F = [[0,1],[0,0]], G = [0,1]^T, R = 1:
     *   p12^2 = q11,  p22^2 = 2 p12 + q22,  p11 = p12 p22 - q12   (stabilising: p12, p22 > 0) */
    double p11, p12, p22, tr, det, disc, lam_q, lam_p;
    if (!(isfinite(q11) && isfinite(q12) && isfinite(q22)))
        return -1;
    if (!(q11 > 0.0 && q11 * q22 - q12 * q12 > 0.0))
        return -1;
    p12 = sqrt(q11);
    p22 = sqrt(2.0 * p12 + q22);
    p11 = p12 * p22 - q12;
    if (!(p11 > 0.0 && p11 * p22 - p12 * p12 > 0.0))
        return -1;
    /* eigenvalues of a symmetric 2x2: tr/2 -+ sqrt((a-d)^2/4 + b^2) */
    tr = 0.5 * (q11 + q22);
    disc = sqrt(0.25 * (q11 - q22) * (q11 - q22) + q12 * q12);
    lam_q = tr - disc;
    tr = 0.5 * (p11 + p22);
    disc = sqrt(0.25 * (p11 - p22) * (p11 - p22) + p12 * p12);
    lam_p = tr + disc;
    det = lam_q / lam_p;
    if (q11 == 1.0 && q12 == 0.0 && q22 == 1.0) { /* the closed form (45) exactly, as Python */
        p11 = sqrt(3.0);
        p12 = 1.0;
        p22 = sqrt(3.0);
        det = 1.0 / (1.0 + sqrt(3.0));
    }
    P[0] = p11;
    P[1] = p12;
    P[2] = p22;
    *gamma = det;
    return 0;
}

int sea_clf_init(sea_clf_t *c, double J, double b, double k, double eps, double tau_max,
                 double q11, double q12, double q22)
{
    double P[3], gamma, inv, kj;
    if (sea_care(q11, q12, q22, P, &gamma) != 0)
        return -1;
    if (!(J > 0.0 && b > 0.0 && k > 0.0 && eps > 0.0 && tau_max > 0.0))
        return -1;
    inv = 1.0 / eps;
    c->p11 = (float)(P[0] * inv * inv);
    c->p12 = (float)(P[1] * inv);
    c->p22 = (float)P[2];
    c->ge = (float)(gamma / eps);
    kj = k / J;
    c->k = (float)k;
    c->kj = (float)kj;
    c->kjb = (float)(kj * b);
    c->tau_max = (float)tau_max;
    return 0;
}

void sea_clf_solve(const sea_clf_t *c, float theta_delta, float theta_delta_dot, float tau_d,
                   float tau_d_dot, float tau_d_ddot, sea_clf_result_t *r)
{
    const float kth = c->k * theta_delta;
    const float e = kth - tau_d;
    const float ed = c->k * theta_delta_dot - tau_d_dot;
    const float a = c->p11 * e + c->p12 * ed;
    const float cc = c->p12 * e + c->p22 * ed;
    const float v = e * a + ed * cc;
    const float psi1z = cc + cc;
    const float psi0 = (a + a) * ed + c->ge * v - psi1z * (c->kjb * theta_delta_dot + c->kj * kth + tau_d_ddot);
    const float psi1 = psi1z * c->kj;
    const float tm = c->tau_max;
    if (psi0 > 0.0f) {
        r->active = 1;
        if (psi0 < SEA_TAU_QP_LIMIT * fabsf(psi1)) {
            const float tau_qp = -psi0 / psi1;
            if (tau_qp > tm) {
                r->tau_m = tm;
                r->saturated = 1;
            } else if (tau_qp < -tm) {
                r->tau_m = -tm;
                r->saturated = 1;
            } else {
                r->tau_m = tau_qp;
                r->saturated = 0;
            }
            r->tau_qp = tau_qp;
        } else { /* degenerate: psi1 ~ 0 (or psi0 = inf) */
            const int bounded = !isinf(tm);
            if (psi1 > 0.0f) {
                r->tau_qp = -SEA_TAU_QP_LIMIT;
                r->tau_m = bounded ? -tm : 0.0f;
            } else if (psi1 < 0.0f) {
                r->tau_qp = SEA_TAU_QP_LIMIT;
                r->tau_m = bounded ? tm : 0.0f;
            } else { /* 0 or NaN: every torque violates equally */
                r->tau_qp = 0.0f;
                r->tau_m = 0.0f;
            }
            r->saturated = 1;
        }
    } else { /* also NaN psi0 */
        r->active = 0;
        r->tau_m = 0.0f;
        r->tau_qp = 0.0f;
        r->saturated = 0;
    }
#ifdef SEA_MUTANT_TAU_SCALE /* a deliberately broken build (tests show they reject it) */
    r->tau_m *= SEA_MUTANT_TAU_SCALE;
#endif
    r->V = v;
    r->psi0 = psi0;
    r->psi1 = psi1;
    r->e = e;
    r->e_dot = ed;
}

int sea_pd_init(sea_pd_t *p, double J, double b, double k, double kp, double kd, double tau_max, int dob,
                double cutoff_hz, double dt_s)
{
    double wq;
    if (!(J > 0.0 && b > 0.0 && k > 0.0 && kp >= 0.0 && kd >= 0.0 && tau_max > 0.0))
        return -1;
    if (dob && !(cutoff_hz > 0.0 && dt_s > 0.0))
        return -1;
    wq = 2.0 * 3.14159265358979323846 * cutoff_hz;
    p->k = (float)k;
    p->bk = (float)(b / k);
    p->jk = (float)(J / k);
    p->kp = (float)kp;
    p->kd = (float)kd;
    p->tau_max = (float)tau_max;
    p->dob = (uint8_t)(dob != 0);
    p->alpha = (float)(-expm1(-wq * dt_s));
    p->c2 = (float)(J / k * wq * wq);
    p->c1 = (float)(b / k * wq);
    p->ys0 = p->ys1 = p->yu0 = p->yu1 = p->u_prev = p->d_hat = 0.0f;
    return 0;
}

void sea_pd_solve(sea_pd_t *p, float theta_delta, float theta_delta_dot, float tau_d, float tau_d_dot,
                  float tau_d_ddot, sea_clf_result_t *r)
{
    const float e = p->k * theta_delta - tau_d;
    const float ed = p->k * theta_delta_dot - tau_d_dot;
    float u = (tau_d + p->bk * tau_d_dot + p->jk * tau_d_ddot) - p->kp * e - p->kd * ed;
    if (p->dob) {
        const float a = p->alpha;
        const float x = p->k * theta_delta;
        p->ys0 = p->ys0 + a * (x - p->ys0);
        p->ys1 = p->ys1 + a * (p->ys0 - p->ys1);
        p->yu0 = p->yu0 + a * (p->u_prev - p->yu0);
        p->yu1 = p->yu1 + a * (p->yu0 - p->yu1);
        p->d_hat = p->c2 * (x - 2.0f * p->ys0 + p->ys1) + p->c1 * (p->ys0 - p->ys1) + p->ys1 - p->yu1;
        u = u - p->d_hat;
    }
    r->tau_qp = u;
    r->active = 1;
    if (u > p->tau_max) {
        r->tau_m = p->tau_max;
        r->saturated = 1;
    } else if (u < -p->tau_max) {
        r->tau_m = -p->tau_max;
        r->saturated = 1;
    } else {
        r->tau_m = u;
        r->saturated = 0;
    }
#ifdef SEA_MUTANT_TAU_SCALE
    r->tau_m *= SEA_MUTANT_TAU_SCALE;
#endif
    r->V = e * e;
    r->psi0 = r->psi1 = 0.0f;
    r->e = e;
    r->e_dot = ed;
}

void sea_pd_applied(sea_pd_t *p, float tau_m) { p->u_prev = tau_m; }

void sea_rate_init(sea_rate_t *r, double dt_s, double cutoff_hz)
{
    r->plain = isinf(cutoff_hz) ? 1 : 0;
    r->alpha = r->plain ? 1.0f : (float)(-expm1(-2.0 * 3.14159265358979323846 * cutoff_hz * dt_s));
    r->pole = 1.0f - r->alpha;
    r->inv_dt = (float)(1.0 / dt_s);
    r->prev = 0.0f;
    r->rate = 0.0f;
    r->has_prev = 0;
}

float sea_rate_update(sea_rate_t *r, float theta, uint32_t steps)
{
    float d, a;
    if (!r->has_prev) {
        r->has_prev = 1;
        r->prev = theta;
        r->rate = 0.0f;
        return 0.0f;
    }
    if (steps == 1u) {
        d = (theta - r->prev) * r->inv_dt;
        a = r->alpha;
    } else {
        d = (theta - r->prev) * (r->inv_dt / (float)steps);
        a = 1.0f - powf(r->pole, (float)steps);
    }
    r->prev = theta;
    r->rate = r->plain ? d : r->rate + a * (d - r->rate);
    return r->rate;
}

float sea_theta_delta(uint32_t motor_counts, uint32_t joint_counts, uint32_t counts_per_rev)
{
    const int64_t cpr = (int64_t)counts_per_rev;
    const int64_t half = cpr / 2;
    int64_t d = ((int64_t)motor_counts - (int64_t)joint_counts + half) % cpr;
    if (d < 0)
        d += cpr;
    d -= half;
    return (float)d * (float)(6.283185307179586 / (double)counts_per_rev);
}
