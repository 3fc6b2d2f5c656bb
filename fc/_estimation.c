/* The estimator's per-IMU-sample arithmetic in C: the attitude step and the NED propagation of
 * Estimator.on_imu (fc/estimator.py), the pose fusion's walks over the stored steps (_rotate_attitude and
 * _fuse's replay, and both at once with the correction between them for a pose: pose_correct, after pose_innovation, its
 * comparison before the gates) and
 * RateObserver.update's filter step (fc/rate_observer.py). The same
 * operations in the same order as the Python, so both give bit-identical results; build flags forbid FMA
 * contraction and builtin math.
 *
 * Only a fast path: a function returns None, having changed nothing, whenever the Python might not run
 * plain IEEE arithmetic (an input that is not a float, a value that is not finite, a division by zero, where
 * Python raises); the caller then runs its Python code. */
#include "_native.h"

/* quat_step(quat, wx, wy, wz, dt) -> quat: q <- q * exp(w dt / 2), normalised (Estimator.on_imu, dt > 0) */
static PyObject *quat_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "quat_step(quat, wx, wy, wz, dt)");
        return NULL;
    }
    double q[4], wx, wy, wz, dt;
    if (!qs_floats(args[0], q, 4) || !qs_float(args[1], &wx) || !qs_float(args[2], &wy) || !qs_float(args[3], &wz)
        || !qs_float(args[4], &dt))
        Py_RETURN_NONE;
    const double qw = q[0], qx = q[1], qy = q[2], qz = q[3];
    double angle = sqrt(wx * wx + wy * wy + wz * wz) * dt;
    if (!isfinite(angle)) Py_RETURN_NONE; /* math.cos(inf) raises */
    double c, k;
    if (angle > 1e-12) {
        c = cos(0.5 * angle);
        k = sin(0.5 * angle) / angle * dt;
    } else {
        c = 1.0;
        k = 0.5 * dt;
    }
    double dx = wx * k, dy = wy * k, dz = wz * k;
    double nw = ((qw * c - qx * dx) - qy * dy) - qz * dz;
    double nx = ((qw * dx + qx * c) + qy * dz) - qz * dy;
    double ny = ((qw * dy - qx * dz) + qy * c) + qz * dx;
    double nz = ((qw * dz + qx * dy) - qy * dx) + qz * c;
    double norm2 = ((nw * nw + nx * nx) + ny * ny) + nz * nz;
    if (!(norm2 > 0.0) || !isfinite(norm2)) Py_RETURN_NONE; /* 1/sqrt(0) raises; keep NaN Python's */
    double n = 1.0 / sqrt(norm2);
    double out[4] = {nw * n, nx * n, ny * n, nz * n};
    if (!qs_all_finite(out, 4)) Py_RETURN_NONE;
    return qs_tuple_d(out, 4);
}

/* propagate_ned(x, quat, accel_frd, dt, g) -> a_ned: R(q) f + g e3, then x (9: p, v, bias per NED axis)
 * carried dt ahead in place (Estimator.on_imu with Estimator._propagate) */
static PyObject *propagate_ned(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "propagate_ned(x, quat, accel_frd, dt, g)");
        return NULL;
    }
    double x[9], q[4], f[3], dt, g;
    if (!PyList_CheckExact(args[0]) || !qs_floats(args[0], x, 9) || !qs_floats(args[1], q, 4) || !qs_floats(args[2], f, 3)
        || !qs_float(args[3], &dt) || !qs_float(args[4], &g))
        Py_RETURN_NONE;
    double a[3];
    qs_rotate_body_to_ned(q, f, a);
    a[2] = a[2] + g;
    double h = 0.5 * dt * dt;
    for (int i = 0; i < 3; i++) {
        double acc = a[i] - x[3 * i + 2];
        x[3 * i] = x[3 * i] + (x[3 * i + 1] * dt + h * acc);
        x[3 * i + 1] = x[3 * i + 1] + acc * dt;
    }
    if (!qs_all_finite(x, 9) || !qs_all_finite(a, 3)) Py_RETURN_NONE;
    if (qs_store(args[0], x, 9) < 0) return NULL;
    return qs_tuple_d(a, 3);
}

/* observe(torque, torque_cmd, rate, accel, p, inertia_diag, motor_time_constant_s, gyro, dt, accel_walk,
 *         gyro_noise) -> rates: RateObserver.update's step once started (0 < dt < 0.1); the lists torque,
 * rate, accel (3) and p (3 lists of 4) are updated in place, as the Python does */
static PyObject *observe(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 11) {
        PyErr_SetString(PyExc_TypeError, "observe takes 11 arguments");
        return NULL;
    }
    double tau[3], cmd[3], rate[3], acc[3], p[3][4], jd[3], tc, gyro[3], dt, aw, gn;
    PyObject *plist = args[4];
    if (!PyList_CheckExact(args[0]) || !PyList_CheckExact(args[2]) || !PyList_CheckExact(args[3])
        || !PyList_CheckExact(plist) || PyList_GET_SIZE(plist) != 3)
        Py_RETURN_NONE;
    if (!qs_floats(args[0], tau, 3) || !qs_floats(args[1], cmd, 3) || !qs_floats(args[2], rate, 3) || !qs_floats(args[3], acc, 3)
        || !qs_floats(args[5], jd, 3) || !qs_float(args[6], &tc) || !qs_floats(args[7], gyro, 3) || !qs_float(args[8], &dt)
        || !qs_float(args[9], &aw) || !qs_float(args[10], &gn))
        Py_RETURN_NONE;
    for (int i = 0; i < 3; i++) {
        if (!qs_floats(PyList_GET_ITEM(plist, i), p[i], 4)) Py_RETURN_NONE;
    }
    if (tc > 0.0) {
        double k = 1.0 - exp(-dt / tc);
        for (int i = 0; i < 3; i++) tau[i] = tau[i] + k * (cmd[i] - tau[i]);
    } else {
        for (int i = 0; i < 3; i++) tau[i] = cmd[i];
    }
    const double jx = jd[0], jy = jd[1], jz = jd[2], wx = rate[0], wy = rate[1], wz = rate[2];
    if (jx == 0.0 || jy == 0.0 || jz == 0.0) Py_RETURN_NONE;
    double model[3] = {(tau[0] - (wy * jz * wz - wz * jy * wy)) / jx, (tau[1] - (wz * jx * wx - wx * jz * wz)) / jy,
                       (tau[2] - (wx * jy * wy - wy * jx * wx)) / jz};
    double q = aw * aw * dt, r = gn * gn;
    double np_[3][4];
    for (int i = 0; i < 3; i++) {
        double w = rate[i] + (model[i] + acc[i]) * dt;
        double p11 = p[i][0], p12 = p[i][1], p21 = p[i][2], p22 = p[i][3];
        double n11 = (p11 + dt * (p21 + p12)) + dt * dt * p22, n12 = p12 + dt * p22, n21 = p21 + dt * p22,
               n22 = p22 + q;
        double s = n11 + r;
        if (s == 0.0) Py_RETURN_NONE;
        double k1 = n11 / s, k2 = n21 / s;
        double innovation = gyro[i] - w;
        rate[i] = w + k1 * innovation;
        acc[i] = acc[i] + k2 * innovation;
        np_[i][0] = (1.0 - k1) * n11;
        np_[i][1] = (1.0 - k1) * n12;
        np_[i][2] = n21 - k2 * n11;
        np_[i][3] = n22 - k2 * n12;
    }
    if (!qs_all_finite(tau, 3) || !qs_all_finite(rate, 3) || !qs_all_finite(acc, 3) || !qs_all_finite(&np_[0][0], 12))
        Py_RETURN_NONE;
    if (qs_store(args[0], tau, 3) < 0 || qs_store(args[2], rate, 3) < 0 || qs_store(args[3], acc, 3) < 0) return NULL;
    for (int i = 0; i < 3; i++) {
        PyObject *row = qs_list_d(np_[i], 4);
        if (row == NULL) return NULL;
        PyList_SetItem(plist, i, row);
    }
    return qs_tuple_d(rate, 3);
}

/* The pose fusion's walks over the stored IMU steps: entries (time_us, quat, x, a_ned, dt, accel_frd) of the
 * estimator's history (a deque), items from some index to the end; at most MAX_REPLAY of them (a longer
 * tail is left to the Python). Every entry is read and checked before any is replaced. */
#define MAX_REPLAY 256

/* common/rotation.py's quat_normalize(quat_multiply(a, b)): the Hamilton product, divided by its norm (the
 * identity for a zero one) */
static void multiply_normalize(const double *a, const double *b, double *out)
{
    double m[4];
    qs_quat_multiply(a, b, m);
    double n = sqrt(((m[0] * m[0] + m[1] * m[1]) + m[2] * m[2]) + m[3] * m[3]);
    if (n == 0.0) {
        out[0] = 1.0;
        out[1] = out[2] = out[3] = 0.0;
        return;
    }
    for (int i = 0; i < 4; i++) out[i] = m[i] / n;
}

/* the entry at j of the history as a new reference, NULL on an error; *ok 0 when it is not a 6-tuple */
static PyObject *entry(PyObject *history, Py_ssize_t j, int *ok)
{
    PyObject *e = PySequence_GetItem(history, j);
    *ok = e != NULL && PyTuple_CheckExact(e) && PyTuple_GET_SIZE(e) == 6;
    return e;
}

/* history[first + k] = entries[k] with item `at` replaced by the tuple of floats values[k * width ...], for
 * k < count; -1 on an error */
static int put_back(PyObject *history, Py_ssize_t first, PyObject **entries, Py_ssize_t count, int at,
                    const double *values, int width)
{
    for (Py_ssize_t k = 0; k < count; k++) {
        PyObject *value = qs_tuple_d(values + k * width, width), *out = value ? PyTuple_New(6) : NULL;
        if (out == NULL) {
            Py_XDECREF(value);
            return -1;
        }
        for (int m = 0; m < 6; m++) {
            PyObject *item = m == at ? value : PyTuple_GET_ITEM(entries[k], m);
            if (m != at) Py_INCREF(item);
            PyTuple_SET_ITEM(out, m, item);
        }
        int rc = PySequence_SetItem(history, first + k, out);
        Py_DECREF(out);
        if (rc < 0) return -1;
    }
    return 0;
}

/* drops the `held` entries read; returns result */
static PyObject *released(PyObject **entries, Py_ssize_t held, PyObject *result)
{
    for (Py_ssize_t k = 0; k < held; k++) Py_DECREF(entries[k]);
    return result;
}

/* rotate_attitudes(quat, history, since, dq, body) -> quat: Estimator._rotate_attitude; the stored attitudes
 * from index `since` on (none if since is None) are corrected in place, the corrected attitude is returned */
static PyObject *rotate_attitudes(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "rotate_attitudes(quat, history, since, dq, body)");
        return NULL;
    }
    double q[4], dq[4], now[4], fixed[MAX_REPLAY][4];
    PyObject *history = args[1], *entries[MAX_REPLAY];
    if (!qs_floats(args[0], q, 4) || !qs_floats(args[3], dq, 4) || !PyBool_Check(args[4])
        || (args[2] != Py_None && !PyLong_CheckExact(args[2])))
        Py_RETURN_NONE;
    const int body = args[4] == Py_True;
    Py_ssize_t n = PySequence_Size(history), since = n;
    if (n < 0) return NULL;
    if (args[2] != Py_None) {
        int overflow;
        long long s = PyLong_AsLongLongAndOverflow(args[2], &overflow);
        if (overflow || s < 0 || s > n || n - s > MAX_REPLAY) Py_RETURN_NONE;
        since = (Py_ssize_t)s;
    }
    Py_ssize_t count = n - since, held = 0;
    PyObject *result = NULL;
    for (Py_ssize_t k = 0; k < count; k++) {
        int ok;
        PyObject *e = entry(history, since + k, &ok);
        if (e == NULL) goto done;
        entries[held++] = e;
        double stored[4];
        if (!ok || !qs_floats(PyTuple_GET_ITEM(e, 1), stored, 4)) goto none;
        if (body) multiply_normalize(stored, dq, fixed[k]);
        else multiply_normalize(dq, stored, fixed[k]);
        if (!qs_all_finite(fixed[k], 4)) goto none;
    }
    if (body) multiply_normalize(q, dq, now);
    else multiply_normalize(dq, q, now);
    if (!qs_all_finite(now, 4)) goto none;
    if (put_back(history, since, entries, count, 1, &fixed[0][0], 4) == 0) result = qs_tuple_d(now, 4);
    goto done;
none:
    result = Py_NewRef(Py_None);
done:
    return released(entries, held, result);
}

/* replay(history, i, x) -> x: Estimator._fuse's replay; from the corrected state x (a list of 9: p, v, bias per
 * NED axis) at entry i, each later stored step is carried again with its own a_ned and dt (Estimator._propagate)
 * and its stored state replaced; the state after the last one is returned (a new list) */
static PyObject *replay(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "replay(history, i, x)");
        return NULL;
    }
    double x[9], states[MAX_REPLAY][9];
    PyObject *history = args[0], *entries[MAX_REPLAY];
    if (!PyLong_CheckExact(args[1]) || !PyList_CheckExact(args[2]) || !qs_floats(args[2], x, 9)) Py_RETURN_NONE;
    Py_ssize_t n = PySequence_Size(history);
    if (n < 0) return NULL;
    int overflow;
    long long i = PyLong_AsLongLongAndOverflow(args[1], &overflow);
    if (overflow || i < 0 || i >= n || n - 1 - i > MAX_REPLAY) Py_RETURN_NONE;
    Py_ssize_t count = n - 1 - (Py_ssize_t)i, held = 0;
    PyObject *result = NULL;
    for (Py_ssize_t k = 0; k < count; k++) {
        int ok;
        PyObject *e = entry(history, (Py_ssize_t)i + 1 + k, &ok);
        if (e == NULL) goto done;
        entries[held++] = e;
        double a[3], dt;
        if (!ok || !qs_floats(PyTuple_GET_ITEM(e, 3), a, 3) || !qs_float(PyTuple_GET_ITEM(e, 4), &dt)) goto none;
        double hh = 0.5 * dt * dt;
        for (int axis = 0; axis < 3; axis++) {
            double acc = a[axis] - x[3 * axis + 2];
            x[3 * axis] = x[3 * axis] + (x[3 * axis + 1] * dt + hh * acc);
            x[3 * axis + 1] = x[3 * axis + 1] + acc * dt;
        }
        if (!qs_all_finite(x, 9)) goto none;
        for (int m = 0; m < 9; m++) states[k][m] = x[m];
    }
    if (put_back(history, (Py_ssize_t)i + 1, entries, count, 2, &states[0][0], 9) == 0)
        result = qs_list_d(x, 9);
    goto done;
none:
    result = Py_NewRef(Py_None);
done:
    return released(entries, held, result);
}

/* Estimator._propagate: x (9) carried dt ahead at a (3) */
static void carry(double *x, const double *a, double dt)
{
    double h = 0.5 * dt * dt;
    for (int axis = 0; axis < 3; axis++) {
        double acc = a[axis] - x[3 * axis + 2];
        x[3 * axis] = x[3 * axis] + (x[3 * axis + 1] * dt + h * acc);
        x[3 * axis + 1] = x[3 * axis + 1] + acc * dt;
    }
}

/* pose_innovation(history, t_us, quat, x, pose_quat, velocity_frd) -> (i, v_ned, ex, ey, ez, att_err, p_then,
 * v_then): what Estimator.on_pose compares before its gates (once it has a pose): the pose's velocity in NED
 * (rotate_body_to_ned), the stored step at the pose's time (_rewind: None before the first), the attitude error
 * 2 sgn(w) (x, y, z) of q_then^-1 * q_pose against that step's attitude (quat without one) and its size, and the
 * position and velocity predicted for the pose's time (_predicted). Reads only; None where the Python answers. */
static PyObject *pose_innovation(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "pose_innovation(history, t_us, quat, x, pose_quat, velocity_frd)");
        return NULL;
    }
    PyObject *history = args[0], *e = NULL, *result = NULL;
    long long t_us;
    double q[4], x[9], pq[4], vb[3];
    if (!qs_int64(args[1], &t_us) || !qs_floats(args[2], q, 4) || !PyList_CheckExact(args[3]) || !qs_floats(args[3], x, 9)
        || !qs_floats(args[4], pq, 4) || !qs_floats(args[5], vb, 3))
        Py_RETURN_NONE;
    qs_rotate_body_to_ned(pq, vb, vb); /* the pose's velocity in NED */
    Py_ssize_t n = PySequence_Size(history), i = -1;
    if (n < 0) return NULL;
    double then[4] = {q[0], q[1], q[2], q[3]}, xt[9];
    for (int m = 0; m < 9; m++) xt[m] = x[m];
    if (n > 0) { /* _rewind: the newest stored step at or before t_us, none before the first */
        int ok;
        long long t0;
        e = entry(history, 0, &ok);
        if (e == NULL) return NULL;
        if (!ok || !qs_int64(PyTuple_GET_ITEM(e, 0), &t0)) goto none;
        if (t_us >= t0) {
            for (Py_ssize_t j = n - 1; j >= 0; j--) {
                long long tj;
                Py_DECREF(e);
                e = entry(history, j, &ok);
                if (e == NULL) return NULL;
                if (!ok || !qs_int64(PyTuple_GET_ITEM(e, 0), &tj)) goto none;
                if (tj <= t_us) {
                    i = j;
                    break;
                }
            }
        }
        if (i >= 0) { /* e is entry i: its attitude, and its state carried to t_us (_predicted) */
            long long t_i, diff;
            double a[3];
            if (!qs_int64(PyTuple_GET_ITEM(e, 0), &t_i) || !qs_floats(PyTuple_GET_ITEM(e, 1), then, 4)
                || !qs_floats(PyTuple_GET_ITEM(e, 2), xt, 9) || !qs_floats(PyTuple_GET_ITEM(e, 3), a, 3)
                || __builtin_sub_overflow(t_us, t_i, &diff))
                goto none;
            double lead = (double)diff * 1e-6;
            if (lead > 0.0) carry(xt, a, lead);
        }
    }
    const double inverse[4] = {then[0], -then[1], -then[2], -then[3]};
    double err[4];
    qs_quat_multiply(inverse, pq, err); /* quat_multiply((w, -x, -y, -z), pose_quat): q_then^-1 * q_pose */
    const double sgn = err[0] >= 0.0 ? 1.0 : -1.0;
    const double ex = 2.0 * sgn * err[1], ey = 2.0 * sgn * err[2], ez = 2.0 * sgn * err[3];
    const double att = sqrt((ex * ex + ey * ey) + ez * ez);
    if (!qs_all_finite(vb, 3) || !qs_all_finite(xt, 9) || !isfinite(err[0]) || !isfinite(att)) goto none;
    PyObject *index = i >= 0 ? PyLong_FromSsize_t(i) : Py_NewRef(Py_None);
    if (index == NULL) goto done;
    result = qs_pack(8, index, qs_tuple_d(vb, 3), qs_d(ex), qs_d(ey), qs_d(ez), qs_d(att), qs_f3(xt[0], xt[3], xt[6]),
                     qs_f3(xt[1], xt[4], xt[7]));
    goto done;
none:
    result = Py_NewRef(Py_None);
done:
    Py_XDECREF(e);
    return result;
}

/* pose_correct(quat, history, i, gyro_bias, t_us, ex, ey, ez, att_gain, bias_gain, k, position_ned, v_ned)
 *   -> (quat, x): the rest of Estimator.on_pose once its gates let the pose in. The attitude turned by
 * quat_from_rotation_vector(att_gain * e), now and in the stored steps from i on (_rotate_attitude, body axes);
 * the gyro bias moved by -bias_gain * e (the list, in place); position and velocity corrected at the pose's time
 * t_us through k (3 x 2, the same for each NED axis: _fuse with on_pose's correct()) and replayed to now. x is
 * None when i is None (no stored step: _fuse does nothing). None, with nothing changed, wherever the Python
 * walks (rotate_attitudes' and replay's refusals) or anything is not a finite float. */
static PyObject *pose_correct(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 13) {
        PyErr_SetString(PyExc_TypeError, "pose_correct takes 13 arguments");
        return NULL;
    }
    double q[4], bias[3], ex, ey, ez, ag, kb, k[3][2], pos[3], vel[3];
    PyObject *history = args[1], *krows = args[10], *entries[MAX_REPLAY];
    long long t_us;
    if (!qs_floats(args[0], q, 4) || !PyList_CheckExact(args[3]) || !qs_floats(args[3], bias, 3) || !qs_int64(args[4], &t_us)
        || !qs_float(args[5], &ex) || !qs_float(args[6], &ey) || !qs_float(args[7], &ez) || !qs_float(args[8], &ag)
        || !qs_float(args[9], &kb) || !PyTuple_CheckExact(krows) || PyTuple_GET_SIZE(krows) != 3
        || !qs_floats(args[11], pos, 3) || !qs_floats(args[12], vel, 3))
        Py_RETURN_NONE;
    for (int r = 0; r < 3; r++) {
        if (!qs_floats(PyTuple_GET_ITEM(krows, r), k[r], 2)) Py_RETURN_NONE;
    }
    Py_ssize_t n = PySequence_Size(history), since = n;
    if (n < 0) return NULL;
    if (args[2] != Py_None) {
        long long s;
        if (!qs_int64(args[2], &s) || s < 0 || s >= n || n - s > MAX_REPLAY) Py_RETURN_NONE;
        since = (Py_ssize_t)s;
    }
    double dq[4];
    if (!qs_quat_from_rotation_vector(ag * ex, ag * ey, ag * ez, dq) || !qs_all_finite(dq, 4)) Py_RETURN_NONE;
    double now[4], fixed[MAX_REPLAY][4], states[MAX_REPLAY][9], x[9];
    multiply_normalize(q, dq, now);
    const double nb[3] = {bias[0] - kb * ex, bias[1] - kb * ey, bias[2] - kb * ez};
    if (!qs_all_finite(now, 4) || !qs_all_finite(nb, 3)) Py_RETURN_NONE;
    Py_ssize_t count = n - since, held = 0;
    PyObject *result = NULL;
    for (Py_ssize_t j = 0; j < count; j++) { /* every entry read and checked before any is replaced */
        int ok;
        PyObject *e = entry(history, since + j, &ok);
        if (e == NULL) goto done;
        entries[held++] = e;
        double stored[4], a[3], dt;
        if (!ok || !qs_floats(PyTuple_GET_ITEM(e, 1), stored, 4) || !qs_floats(PyTuple_GET_ITEM(e, 3), a, 3)) goto none;
        multiply_normalize(stored, dq, fixed[j]);
        if (!qs_all_finite(fixed[j], 4)) goto none;
        if (j == 0) { /* _fuse at the entry of the pose's time: carried to it, corrected, carried back */
            long long t_i, diff;
            if (!qs_int64(PyTuple_GET_ITEM(e, 0), &t_i) || !qs_floats(PyTuple_GET_ITEM(e, 2), x, 9)
                || __builtin_sub_overflow(t_us, t_i, &diff))
                goto none;
            double lead = (double)diff * 1e-6;
            if (lead > 0.0) carry(x, a, lead);
            for (int axis = 0; axis < 3; axis++) {
                const int o = 3 * axis;
                double e0 = pos[axis] - x[o], e1 = vel[axis] - x[o + 1];
                x[o] = x[o] + (k[0][0] * e0 + k[0][1] * e1);
                x[o + 1] = x[o + 1] + (k[1][0] * e0 + k[1][1] * e1);
                x[o + 2] = x[o + 2] + (k[2][0] * e0 + k[2][1] * e1);
            }
            if (lead > 0.0) carry(x, a, -lead);
            for (int m = 0; m < 9; m++) states[0][m] = x[m];
        } else { /* the replay: each later step carried again with its own a_ned and dt */
            if (!qs_float(PyTuple_GET_ITEM(e, 4), &dt)) goto none;
            carry(x, a, dt);
            for (int m = 0; m < 9; m++) states[j][m] = x[m];
        }
        if (!qs_all_finite(states[j], 9)) goto none;
    }
    for (Py_ssize_t j = 0; j < count; j++) { /* the stored attitude (item 1) and state (item 2) of each */
        PyObject *quat = qs_tuple_d(fixed[j], 4), *state = quat ? qs_tuple_d(states[j], 9) : NULL;
        PyObject *out = state ? PyTuple_New(6) : NULL;
        if (out == NULL) {
            Py_XDECREF(quat);
            Py_XDECREF(state);
            goto done;
        }
        for (int m = 0; m < 6; m++) {
            PyObject *item = m == 1 ? quat : m == 2 ? state : PyTuple_GET_ITEM(entries[j], m);
            if (m != 1 && m != 2) Py_INCREF(item);
            PyTuple_SET_ITEM(out, m, item);
        }
        int rc = PySequence_SetItem(history, since + j, out);
        Py_DECREF(out);
        if (rc < 0) goto done;
    }
    if (qs_store(args[3], nb, 3) < 0) goto done;
    if (count == 0) {
        result = qs_pack(2, qs_tuple_d(now, 4), Py_NewRef(Py_None));
    } else {
        result = qs_pack(2, qs_tuple_d(now, 4), qs_list_d(x, 9));
    }
    goto done;
none:
    result = Py_NewRef(Py_None);
done:
    return released(entries, held, result);
}

static PyMethodDef methods[] = {
    {"quat_step", (PyCFunction)(void (*)(void))quat_step, METH_FASTCALL,
     "The attitude after one gyro sample, or None where the Python must answer."},
    {"propagate_ned", (PyCFunction)(void (*)(void))propagate_ned, METH_FASTCALL,
     "NED acceleration of the sample; the state carried ahead in place. None where the Python must answer."},
    {"observe", (PyCFunction)(void (*)(void))observe, METH_FASTCALL,
     "RateObserver's filter step in place; the rates. None where the Python must answer."},
    {"rotate_attitudes", (PyCFunction)(void (*)(void))rotate_attitudes, METH_FASTCALL,
     "A pose's attitude correction, now and in the stored steps. None where the Python must answer."},
    {"replay", (PyCFunction)(void (*)(void))replay, METH_FASTCALL,
     "A delayed correction carried through the stored steps. None where the Python must answer."},
    {"pose_innovation", (PyCFunction)(void (*)(void))pose_innovation, METH_FASTCALL,
     "What a pose is compared with before its gates. None where the Python must answer."},
    {"pose_correct", (PyCFunction)(void (*)(void))pose_correct, METH_FASTCALL,
     "A gated-in pose's attitude, bias and position corrections with their replay. None where the Python must answer."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_estimation", "The estimator's per-sample arithmetic in C.",
                                    -1, methods};

PyMODINIT_FUNC PyInit__estimation(void) { return PyModule_Create(&module); }
