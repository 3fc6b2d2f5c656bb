/* The estimator's per-IMU-sample arithmetic in C: the attitude step and the NED propagation of
 * Estimator.on_imu (fc/estimator.py) and RateObserver.update's filter step (fc/rate_observer.py). The same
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
    return Py_BuildValue("(dddd)", out[0], out[1], out[2], out[3]);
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
    const double qw = q[0], qx = q[1], qy = q[2], qz = q[3], ax = f[0], ay = f[1], az = f[2];
    double a[3];
    a[0] = ((1.0 - 2.0 * (qy * qy + qz * qz)) * ax + 2.0 * (qx * qy - qw * qz) * ay) + 2.0 * (qx * qz + qw * qy) * az;
    a[1] = (2.0 * (qx * qy + qw * qz) * ax + (1.0 - 2.0 * (qx * qx + qz * qz)) * ay) + 2.0 * (qy * qz - qw * qx) * az;
    a[2] = ((2.0 * (qx * qz - qw * qy) * ax + 2.0 * (qy * qz + qw * qx) * ay) + (1.0 - 2.0 * (qx * qx + qy * qy)) * az)
           + g;
    double h = 0.5 * dt * dt;
    for (int i = 0; i < 3; i++) {
        double acc = a[i] - x[3 * i + 2];
        x[3 * i] = x[3 * i] + (x[3 * i + 1] * dt + h * acc);
        x[3 * i + 1] = x[3 * i + 1] + acc * dt;
    }
    if (!qs_all_finite(x, 9) || !qs_all_finite(a, 3)) Py_RETURN_NONE;
    if (qs_store(args[0], x, 9) < 0) return NULL;
    return Py_BuildValue("(ddd)", a[0], a[1], a[2]);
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
        PyObject *row = Py_BuildValue("[dddd]", np_[i][0], np_[i][1], np_[i][2], np_[i][3]);
        if (row == NULL) return NULL;
        PyList_SetItem(plist, i, row);
    }
    return Py_BuildValue("(ddd)", rate[0], rate[1], rate[2]);
}

static PyMethodDef methods[] = {
    {"quat_step", (PyCFunction)(void (*)(void))quat_step, METH_FASTCALL,
     "The attitude after one gyro sample, or None where the Python must answer."},
    {"propagate_ned", (PyCFunction)(void (*)(void))propagate_ned, METH_FASTCALL,
     "NED acceleration of the sample; the state carried ahead in place. None where the Python must answer."},
    {"observe", (PyCFunction)(void (*)(void))observe, METH_FASTCALL,
     "RateObserver's filter step in place; the rates. None where the Python must answer."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_estimation", "The estimator's per-sample arithmetic in C.",
                                    -1, methods};

PyMODINIT_FUNC PyInit__estimation(void) { return PyModule_Create(&module); }
