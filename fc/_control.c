/* The fc's per-tick control math in C: PaperController.update (fc/controller.py with the helpers it
 * calls in fc/pd.py, fc/smc.py, fc/attitude.py and common/rotation.py), Mixer.mix's thrust-priority
 * path (fc/mixer.py) and Battery.step's drain at the mixed controls (fc/battery.py). The same arithmetic
 * in the same order as the Python, so both give bit-identical results; build flags forbid FMA contraction
 * and builtin math (no sin+cos fused into sincos).
 *
 * Optional, and only a fast path: a function returns None whenever the Python might not run plain IEEE
 * arithmetic (an input that is not a finite float, an infinite argument to sin/cos/tan or a division by
 * zero, where Python raises, a NaN in the result, whose bits Python's math module may choose otherwise);
 * the caller then runs its Python code, which answers as it always did. Python's min and
 * max keep their argument order (min(a, b) is b only when b < a), so NaN goes the same way here. */
#include "_native.h"

static PyObject *ControlOutput, *SmcOutput, *MixerOutput, *BatteryState; /* namedtuple types, set by set_type */

typedef struct {
    int bad; /* Python would raise or take another path: answer None */
} Guard;

/* Python's max(a, b) and min(a, b) */
static inline double py_max(double a, double b) { return b > a ? b : a; }
static inline double py_min(double a, double b) { return b < a ? b : a; }
static inline double clamp(double x, double lo, double hi) { return py_min(py_max(x, lo), hi); }

static inline double g_div(Guard *g, double a, double b)
{
    if (b == 0.0) g->bad = 1;
    return a / b;
}
static inline double g_sin(Guard *g, double x) { if (isinf(x)) g->bad = 1; return sin(x); }
static inline double g_cos(Guard *g, double x) { if (isinf(x)) g->bad = 1; return cos(x); }
static inline double g_tan(Guard *g, double x) { if (isinf(x)) g->bad = 1; return tan(x); }

/* Python's float %, for a positive finite modulus */
static double py_mod(Guard *g, double a, double m)
{
    if (m == 0.0) { g->bad = 1; return 0.0; }
    double r = fmod(a, m);
    if (r != 0.0) {
        if ((m < 0.0) != (r < 0.0)) r += m;
    } else {
        r = copysign(0.0, m);
    }
    return r;
}

static int any_nan(const double *v, int n)
{
    for (int i = 0; i < n; i++) {
        if (isnan(v[i])) return 1;
    }
    return 0;
}

enum { SW_SIGN = 0, SW_SATURATION = 1, SW_TANH = 2 };

typedef struct { double k1, k2, k3, rho, boundary; int kind; } Axis;

/* fc/smc.py: switch and SlidingModeAxis.update */
static void smc(Guard *g, const Axis *a, double e1, double e2, double e3, double e4, double snap_ref, double *out)
{
    double s = ((a->k1 * e1 + a->k2 * e2) + a->k3 * e3) + e4;
    double sw;
    if (a->kind == SW_SIGN) {
        sw = s > 0.0 ? 1.0 : s < 0.0 ? -1.0 : 0.0;
    } else if (a->kind == SW_SATURATION) {
        double x = g_div(g, s, a->boundary);
        sw = x > 1.0 ? 1.0 : x < -1.0 ? -1.0 : x;
    } else {
        sw = tanh(g_div(g, s, a->boundary));
    }
    sw = -a->rho * sw;
    out[0] = s;
    out[1] = sw;
    out[2] = (snap_ref - ((a->k1 * e2 + a->k2 * e3) + a->k3 * e4)) + sw;
}

/* paper_update(consts, position_ned, velocity_ned, quat, rates_frd, ref_pos, ref_vel, ref_acc, ref_jerk,
 *              ref_snap, yaw_ref, yaw_rate_ref) -> ControlOutput or None
 * consts: (mass, g, horizon, alt_kp, alt_kd, c1_min, c1_max, yaw_kp, yaw_kd, tilt_max, amax, inertia[9],
 *          axis_f (k1, k2, k3, rho, boundary, kind), axis_r (the same)) */
static PyObject *paper_update(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 12) {
        PyErr_SetString(PyExc_TypeError, "paper_update takes 12 arguments");
        return NULL;
    }
    double k[11], j[9], fa[6], ra[6];
    PyObject *consts = args[0];
    if (!PyTuple_CheckExact(consts) || PyTuple_GET_SIZE(consts) != 14) {
        PyErr_SetString(PyExc_TypeError, "paper_update: consts must be a 14-tuple");
        return NULL;
    }
    for (int i = 0; i < 11; i++) {
        if (!qs_float(PyTuple_GET_ITEM(consts, i), &k[i])) Py_RETURN_NONE;
    }
    if (!qs_floats(PyTuple_GET_ITEM(consts, 11), j, 9) || !qs_floats(PyTuple_GET_ITEM(consts, 12), fa, 6)
        || !qs_floats(PyTuple_GET_ITEM(consts, 13), ra, 6))
        Py_RETURN_NONE;
    double pos[3], vel[3], q[4], w[3], rp[3], rv[3], racc[3], rj[3], rs[3], yaw_ref, yaw_rate_ref;
    if (!qs_floats(args[1], pos, 3) || !qs_floats(args[2], vel, 3) || !qs_floats(args[3], q, 4) || !qs_floats(args[4], w, 3)
        || !qs_floats(args[5], rp, 3) || !qs_floats(args[6], rv, 3) || !qs_floats(args[7], racc, 3)
        || !qs_floats(args[8], rj, 3) || !qs_floats(args[9], rs, 3) || !qs_float(args[10], &yaw_ref)
        || !qs_float(args[11], &yaw_rate_ref))
        Py_RETURN_NONE;
    const double mass = k[0], G = k[1], horizon = k[2], alt_kp = k[3], alt_kd = k[4], c1_min = k[5];
    const double c1_max = k[6], yaw_kp = k[7], yaw_kd = k[8], tilt_max = k[9], amax = k[10];
    Axis axf = {fa[0], fa[1], fa[2], fa[3], fa[4], (int)fa[5]}, axr = {ra[0], ra[1], ra[2], ra[3], ra[4], (int)ra[5]};
    Guard gd = {0}, *g = &gd;

    /* common/rotation.py euler_from_quat */
    const double qw = q[0], qx = q[1], qy = q[2], qz = q[3];
    double roll = atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy));
    double sinp = 2.0 * (qw * qy - qz * qx);
    double pitch = asin(sinp > 1.0 ? 1.0 : sinp < -1.0 ? -1.0 : sinp);
    double yaw = atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz));
    /* fc/attitude.py euler_rates */
    double roll_rate, pitch_rate, yaw_rate;
    {
        double sr = g_sin(g, roll), cr = g_cos(g, roll), cp = g_cos(g, pitch), tp = g_tan(g, pitch);
        roll_rate = w[0] + (sr * w[1] + cr * w[2]) * tp;
        pitch_rate = cr * w[1] - sr * w[2];
        yaw_rate = g_div(g, sr * w[1] + cr * w[2], cp);
    }
    /* 1. altitude: fc/pd.py altitude_c1, collective_thrust */
    double h = -pos[2], h_dot = -vel[2], h_ref = -rp[2], h_dot_ref = -rv[2], h_ddot_ref = -racc[2];
    double c1 = (h_ddot_ref - alt_kd * (h_dot - h_dot_ref)) - alt_kp * (h - h_ref);
    c1 = clamp(c1, c1_min, c1_max);
    double big_g = c1 + G;
    double thrust = g_div(g, mass * (c1 + G), py_max(g_cos(g, roll) * g_cos(g, pitch), 0.2));
    /* 2. heading frame */
    double cy = g_cos(g, yaw), sy = g_sin(g, yaw);
#define HEADING(n, e, F, R) do { double n_ = (n), e_ = (e); F = cy * n_ + sy * e_; R = cy * e_ - sy * n_; } while (0)
    double e1_f, e1_r, e2_f, e2_r, ref_acc_f, ref_acc_r, ref_jerk_f, ref_jerk_r, ref_snap_f, ref_snap_r;
    HEADING(pos[0] - rp[0], pos[1] - rp[1], e1_f, e1_r);
    HEADING(vel[0] - rv[0], vel[1] - rv[1], e2_f, e2_r);
    HEADING(racc[0], racc[1], ref_acc_f, ref_acc_r);
    HEADING(rj[0], rj[1], ref_jerk_f, ref_jerk_r);
    HEADING(rs[0], rs[1], ref_snap_f, ref_snap_r);
#undef HEADING
    /* 3. model acceleration and jerk */
    double tp = g_tan(g, pitch), sec_p = g_div(g, 1.0, g_cos(g, pitch));
    double tr = g_tan(g, roll), sec_r = g_div(g, 1.0, g_cos(g, roll));
    double sec_p2 = sec_p * sec_p, sec_r2 = sec_r * sec_r;
    double acc_f = -big_g * tp;
    double acc_r = big_g * tr * sec_p;
    double jerk_f = -big_g * sec_p2 * pitch_rate;
    double jerk_r = big_g * (sec_r2 * sec_p * roll_rate + tr * sec_p * tp * pitch_rate);
    double jerk_ned_f = jerk_f - yaw_rate * acc_r, jerk_ned_r = jerk_r + yaw_rate * acc_f;
    double ef[4] = {e1_f, e2_f, acc_f - ref_acc_f, jerk_ned_f - ref_jerk_f};
    double er[4] = {e1_r, e2_r, acc_r - ref_acc_r, jerk_ned_r - ref_jerk_r};
    /* 4. sliding mode, then the inverse of the model's snap */
    double out_f[3], out_r[3];
    smc(g, &axf, ef[0], ef[1], ef[2], ef[3], ref_snap_f, out_f);
    smc(g, &axr, er[0], er[1], er[2], er[3], ref_snap_r, out_r);
    double snap_f = (out_f[2] + 2.0 * yaw_rate * jerk_r) + yaw_rate * yaw_rate * acc_f;
    double snap_r = (out_r[2] - 2.0 * yaw_rate * jerk_f) + yaw_rate * yaw_rate * acc_r;
    double pitch_acc = g_div(g, -(g_div(g, snap_f, big_g) + 2.0 * sec_p2 * tp * pitch_rate * pitch_rate), sec_p2);
    pitch_acc = clamp(pitch_acc, -amax, amax);
    double n_r = (2.0 * sec_r2 * tr * sec_p * roll_rate * roll_rate + 2.0 * sec_r2 * sec_p * tp * roll_rate * pitch_rate)
                 + tr * sec_p * (tp * tp + sec_p2) * pitch_rate * pitch_rate;
    double roll_acc = g_div(g, (g_div(g, snap_r, big_g) - tr * sec_p * tp * pitch_acc) - n_r, sec_r2 * sec_p);
    roll_acc = clamp(roll_acc, -amax, amax);
    /* 5. tilt limit: fc/controller.py limit_tilt */
    int limited = 0;
    {
        double h2 = 0.5 * horizon * horizon;
        double rpr = (roll + roll_rate * horizon) + roll_acc * h2;
        double ppr = (pitch + pitch_rate * horizon) + pitch_acc * h2;
        double tilt = acos(py_max(-1.0, py_min(1.0, g_cos(g, rpr) * g_cos(g, ppr))));
        if (!(tilt <= tilt_max)) {
            double lo = 0.0, hi = 1.0;
            double cl = g_cos(g, tilt_max);
            for (int i = 0; i < 30; i++) {
                double mid = 0.5 * (lo + hi);
                if (g_cos(g, rpr * mid) * g_cos(g, ppr * mid) >= cl) lo = mid;
                else hi = mid;
            }
            double scale = lo;
            roll_acc = g_div(g, (rpr * scale - roll) - roll_rate * horizon, h2);
            pitch_acc = g_div(g, (ppr * scale - pitch) - pitch_rate * horizon, h2);
            limited = 1;
        }
    }
    roll_acc = clamp(roll_acc, -amax, amax);
    pitch_acc = clamp(pitch_acc, -amax, amax);
    /* 6. yaw: fc/pd.py yaw_accel with common/rotation.py wrap_pi */
    double wrapped = py_mod(g, (yaw - yaw_ref) + M_PI, 2.0 * M_PI) - M_PI;
    double yaw_acc = -yaw_kd * (yaw_rate - yaw_rate_ref) - yaw_kp * wrapped;
    yaw_acc = clamp(yaw_acc, -amax, amax);
    /* fc/attitude.py body_torque */
    double tq[3];
    {
        double sr = g_sin(g, roll), cr = g_cos(g, roll), sp = g_sin(g, pitch), cp = g_cos(g, pitch);
        double rd = roll_rate, pd = pitch_rate, yd = yaw_rate, ra_ = roll_acc, pa = pitch_acc, ya = yaw_acc;
        double p = rd - sp * yd;
        double qq = cr * pd + sr * cp * yd;
        double r = -sr * pd + cr * cp * yd;
        double p_dot = (ra_ - sp * ya) - cp * pd * yd;
        double q_dot = (((cr * pa + sr * cp * ya) - sr * rd * pd) + cr * cp * rd * yd) - sr * sp * pd * yd;
        double r_dot = (((-sr * pa + cr * cp * ya) - cr * rd * pd) - sr * cp * rd * yd) - cr * sp * pd * yd;
        double hx = (j[0] * p + j[1] * qq) + j[2] * r;
        double hy = (j[3] * p + j[4] * qq) + j[5] * r;
        double hz = (j[6] * p + j[7] * qq) + j[8] * r;
        tq[0] = ((j[0] * p_dot + j[1] * q_dot) + j[2] * r_dot) + (qq * hz - r * hy);
        tq[1] = ((j[3] * p_dot + j[4] * q_dot) + j[5] * r_dot) + (r * hx - p * hz);
        tq[2] = ((j[6] * p_dot + j[7] * q_dot) + j[8] * r_dot) + (p * hy - qq * hx);
    }
    double all[] = {thrust, tq[0], tq[1], tq[2], c1, roll_acc, pitch_acc, yaw_acc, out_f[0], out_f[1], out_f[2],
                    out_r[0], out_r[1], out_r[2], ef[0], ef[1], ef[2], ef[3], er[0], er[1], er[2], er[3], roll, pitch, yaw};
    if (gd.bad || any_nan(all, (int)(sizeof all / sizeof all[0]))) Py_RETURN_NONE; /* Python's NaN, Python's way */
    if (ControlOutput == NULL || SmcOutput == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "paper_update: set_type was not called");
        return NULL;
    }
    return qs_make(ControlOutput, 10, qs_d(thrust), qs_f3(tq[0], tq[1], tq[2]), qs_d(c1),
                   qs_f3(roll_acc, pitch_acc, yaw_acc), qs_make(SmcOutput, 3, qs_d(out_f[0]), qs_d(out_f[1]), qs_d(out_f[2])),
                   qs_make(SmcOutput, 3, qs_d(out_r[0]), qs_d(out_r[1]), qs_d(out_r[2])), qs_tuple_d(ef, 4), qs_tuple_d(er, 4),
                   Py_NewRef(limited ? Py_True : Py_False), qs_f3(roll, pitch, yaw));
}

/* mix_thrust_priority(consts, thrust_n, torque_frd_nm) -> MixerOutput or None
 * consts: (f_min, f_max, inv_full, col_t, col_x, col_y, col_z) with the columns as tuples of n floats */
static PyObject *mix_thrust_priority(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    enum { N_MAX = 16 };
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "mix_thrust_priority takes 3 arguments");
        return NULL;
    }
    PyObject *consts = args[0];
    if (!PyTuple_CheckExact(consts) || PyTuple_GET_SIZE(consts) != 7) {
        PyErr_SetString(PyExc_TypeError, "mix_thrust_priority: consts must be a 7-tuple");
        return NULL;
    }
    double lo, hi, inv, thrust, m[3];
    if (!qs_float(PyTuple_GET_ITEM(consts, 0), &lo) || !qs_float(PyTuple_GET_ITEM(consts, 1), &hi)
        || !qs_float(PyTuple_GET_ITEM(consts, 2), &inv) || !qs_float(args[1], &thrust) || !qs_floats(args[2], m, 3))
        Py_RETURN_NONE;
    PyObject *ct = PyTuple_GET_ITEM(consts, 3);
    if (!PyTuple_CheckExact(ct)) Py_RETURN_NONE;
    Py_ssize_t n = PyTuple_GET_SIZE(ct);
    if (n < 1 || n > N_MAX) Py_RETURN_NONE;
    double col_t[N_MAX], col_x[N_MAX], col_y[N_MAX], col_z[N_MAX];
    if (!qs_floats(ct, col_t, n) || !qs_floats(PyTuple_GET_ITEM(consts, 4), col_x, n)
        || !qs_floats(PyTuple_GET_ITEM(consts, 5), col_y, n) || !qs_floats(PyTuple_GET_ITEM(consts, 6), col_z, n))
        Py_RETURN_NONE;
    double t = py_min(py_max(thrust, lo * (double)n), hi * (double)n);
    double base[N_MAX], rp[N_MAX], yaw[N_MAX];
    for (Py_ssize_t i = 0; i < n; i++) {
        base[i] = t * col_t[i];
        rp[i] = m[0] * col_x[i] + m[1] * col_y[i];
    }
    /* Mixer._fit */
#define FIT(B, E, K) do { K = 1.0; for (Py_ssize_t i_ = 0; i_ < n; i_++) { double b_ = (B)[i_], e_ = (E)[i_]; \
        if (e_ > 0.0) { if (b_ + e_ > hi) K = py_min(K, py_max(0.0, (hi - b_) / e_)); } \
        else if (e_ < 0.0 && b_ + e_ < lo) K = py_min(K, py_max(0.0, (lo - b_) / e_)); } } while (0)
    double k_rp, k_y;
    FIT(base, rp, k_rp);
    if (k_rp != 1.0) {
        for (Py_ssize_t i = 0; i < n; i++) rp[i] = k_rp * rp[i];
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        base[i] = base[i] + rp[i];
        yaw[i] = m[2] * col_z[i];
    }
    FIT(base, yaw, k_y);
#undef FIT
    PyObject *controls = PyList_New(n);
    if (controls == NULL) return NULL;
    double total = 0.0;
    for (Py_ssize_t i = 0; i < n; i++) {
        double f = base[i] + k_y * yaw[i];
        f = f < lo ? lo : f > hi ? hi : f;
        total += f;
        double x = f * inv;
        if (!(x >= 0.0)) { /* Python's math.sqrt raises (or a NaN): let the Python answer */
            Py_DECREF(controls);
            Py_RETURN_NONE;
        }
        PyObject *u = PyFloat_FromDouble(sqrt(x));
        if (u == NULL) {
            Py_DECREF(controls);
            return NULL;
        }
        PyList_SET_ITEM(controls, i, u);
    }
    if (MixerOutput == NULL) {
        Py_DECREF(controls);
        PyErr_SetString(PyExc_RuntimeError, "mix_thrust_priority: set_type was not called");
        return NULL;
    }
    return qs_make(MixerOutput, 4, controls, qs_d(total), qs_d(k_rp), qs_d(k_y));
}

/* set_type(name, cls): the namedtuple type a result is made of ("ControlOutput", "SmcOutput", "MixerOutput") */
static PyObject *set_type(PyObject *self, PyObject *args)
{
    const char *name;
    PyObject *cls;
    if (!PyArg_ParseTuple(args, "sO!", &name, &PyType_Type, &cls)) return NULL;
    if (!PyType_IsSubtype((PyTypeObject *)cls, &PyTuple_Type)) {
        PyErr_SetString(PyExc_TypeError, "set_type: a namedtuple type expected");
        return NULL;
    }
    PyObject **slot = strcmp(name, "ControlOutput") == 0 ? &ControlOutput
                      : strcmp(name, "SmcOutput") == 0   ? &SmcOutput
                      : strcmp(name, "MixerOutput") == 0 ? &MixerOutput
                      : strcmp(name, "BatteryState") == 0 ? &BatteryState
                                                         : NULL;
    if (slot == NULL) {
        PyErr_Format(PyExc_ValueError, "set_type: no result is called %s", name);
        return NULL;
    }
    Py_XSETREF(*slot, Py_NewRef(cls));
    Py_RETURN_NONE;
}

/* the parameters Battery.step reads, their keys interned once (each lookup then reuses the key's hash) */
enum { CAPACITY, DRAIN, IDLE_W, EFF, R_INTERNAL, N_CELLS, V_EMPTY, V_CHARGED, EMERGEN, CRIT, LOW, N_BATTERY_PARAMS };
static const char *battery_names[N_BATTERY_PARAMS] = {
    "BAT1_CAPACITY", "SIM_BAT_DRAIN", "BAT_SIM_IDLE_W", "BAT_SIM_EFF", "BAT1_R_INTERNAL", "BAT1_N_CELLS", "BAT1_V_EMPTY",
    "BAT1_V_CHARGED", "BAT_EMERGEN_THR", "BAT_CRIT_THR", "BAT_LOW_THR"};
static PyObject *battery_keys[N_BATTERY_PARAMS];

/* one parameter as a double: an exact finite float, or an exact int a double holds exactly (Python's int-float
 * arithmetic converts it just so); 0 when missing (Python raises) or anything else */
static int battery_param(PyObject *values, int which, int float_only, double *out)
{
    if (battery_keys[which] == NULL && (battery_keys[which] = PyUnicode_InternFromString(battery_names[which])) == NULL) {
        PyErr_Clear();
        return 0;
    }
    PyObject *v = PyDict_GetItemWithError(values, battery_keys[which]);
    if (v == NULL) {
        PyErr_Clear();
        return 0;
    }
    if (PyFloat_CheckExact(v)) {
        *out = PyFloat_AS_DOUBLE(v);
        return isfinite(*out);
    }
    long long i;
    if (float_only || !qs_int64(v, &i) || i > (1LL << 53) || i < -(1LL << 53)) return 0;
    *out = (double)i;
    return 1;
}

/* battery_step(values, km, w_max, consumed_mah, energy_j, current_a, last_us, t_us, controls, armed)
 *   -> (consumed_mah, energy_j, current_a, BatteryState): Battery.step's drain by the rotors' power with
 * _open_circuit_v and _state (fc/battery.py), for SIM_BAT_DRAIN <= 0 (the linear drain is the Python's).
 * values: the parameter dict; controls: up to 16 floats. None, with nothing computed into the Battery, where
 * the Python answers (a missing or odd parameter, a value not finite, ints where the Python keeps ints). */
static PyObject *battery_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 10) {
        PyErr_SetString(PyExc_TypeError, "battery_step takes 10 arguments");
        return NULL;
    }
    if (BatteryState == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "battery_step: set_type was not called");
        return NULL;
    }
    PyObject *values = args[0], *controls = args[8];
    double km, w_max, consumed, energy, current, p[N_BATTERY_PARAMS], u[16];
    long long last_us, t_us, diff;
    if (!PyDict_CheckExact(values) || !qs_float(args[1], &km) || !qs_float(args[2], &w_max) || !qs_float(args[3], &consumed)
        || !qs_float(args[4], &energy) || !qs_float(args[5], &current) || !qs_int64(args[6], &last_us)
        || !qs_int64(args[7], &t_us) || !PyBool_Check(args[9]) || __builtin_sub_overflow(t_us, last_us, &diff))
        Py_RETURN_NONE;
    Py_ssize_t n = PyList_CheckExact(controls) ? PyList_GET_SIZE(controls) : PyTuple_CheckExact(controls) ? PyTuple_GET_SIZE(controls) : -1;
    if (n < 0 || n > 16 || !qs_floats(controls, u, n)) Py_RETURN_NONE;
    for (int k = 0; k < N_BATTERY_PARAMS; k++) {
        if (!battery_param(values, k, k == CAPACITY, &p[k])) Py_RETURN_NONE; /* an int capacity would keep ints */
    }
    if (p[DRAIN] > 0.0) Py_RETURN_NONE; /* PX4's simulator drain: the Python's */
    if (p[CAPACITY] == 0.0 || (args[9] == Py_True && p[EFF] == 0.0)) Py_RETURN_NONE; /* Python divides by them: it raises */
    const int armed = args[9] == Py_True;
    const double cap = p[CAPACITY];
    double dt = last_us < 0 ? 0.0 : py_max(0.0, (double)diff * 1e-6);
    double power = p[IDLE_W];
    if (armed) {
        double k = km * pow(w_max, 3.0) / p[EFF], cubes = 0.0;
        for (Py_ssize_t i = 0; i < n; i++) {
            double c = u[i] < 1.0 ? u[i] : 1.0;
            c = c > 0.0 ? c : 0.0;
            cubes += pow(c, 3.0);
        }
        power += k * cubes;
    }
    double soc = py_max(0.0, 1.0 - consumed / cap); /* _open_circuit_v */
    double volts = p[N_CELLS] * (p[V_EMPTY] + (p[V_CHARGED] - p[V_EMPTY]) * soc) - current * p[R_INTERNAL];
    volts = volts < 1.0 ? 1.0 : volts;
    current = power / volts;
    double used = consumed + current * dt / 3.6;
    consumed = used < cap ? used : cap;
    energy += power * dt;
    double remaining = 1.0 - consumed / cap; /* _state */
    remaining = remaining > 0.0 ? remaining : 0.0;
    long level = 0;
    if (remaining <= p[EMERGEN]) level = 3;
    else if (remaining <= p[CRIT]) level = 2;
    else if (remaining <= p[LOW]) level = 1;
    double out_v = p[N_CELLS] * (p[V_EMPTY] + (p[V_CHARGED] - p[V_EMPTY]) * remaining) - current * p[R_INTERNAL];
    out_v = out_v < 0.0 ? 0.0 : out_v;
    double left_s = current > 0.0 ? (cap - consumed) * 3.6 / current : 0.0;
    const double all[8] = {power, volts, current, consumed, energy, remaining, out_v, left_s};
    if (!qs_all_finite(all, 8)) Py_RETURN_NONE;
    PyObject *cells = PyLong_FromDouble(p[N_CELLS]); /* int(BAT1_N_CELLS) */
    if (cells == NULL) return NULL;
    PyObject *state = qs_make(BatteryState, 8, qs_d(remaining), qs_d(out_v), qs_d(current), qs_d(consumed), qs_d(energy),
                              PyLong_FromLong(level), cells, qs_d(left_s));
    return qs_pack(4, qs_d(consumed), qs_d(energy), qs_d(current), state);
}

static PyMethodDef methods[] = {
    {"paper_update", (PyCFunction)(void (*)(void))paper_update, METH_FASTCALL,
     "PaperController.update's arithmetic; a ControlOutput, or None where the Python must answer."},
    {"mix_thrust_priority", (PyCFunction)(void (*)(void))mix_thrust_priority, METH_FASTCALL,
     "Mixer.mix's thrust-priority arithmetic; a MixerOutput, or None where the Python must answer."},
    {"battery_step", (PyCFunction)(void (*)(void))battery_step, METH_FASTCALL,
     "Battery.step's drain by the rotors' power; (consumed, energy, current, BatteryState), or None."},
    {"set_type", set_type, METH_VARARGS, "The namedtuple type a result is made of."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_control", "The fc's per-tick control math in C.", -1,
                                    methods};

PyMODINIT_FUNC PyInit__control(void) { return PyModule_Create(&module); }
