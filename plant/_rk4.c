/* The plant's RK4 step in C: the same arithmetic, in the same order, as RigidBody.step's
 * Python stages (plant/dynamics.py), so both give bit-identical states. Optional: if this
 * extension is not built, the Python code runs instead. Build flags forbid FMA contraction. */
#include "_native.h"

typedef struct {
    double cx, cy, cz, ct, cd, mx0, my0, mz0;
    double j[9], i[9];
} Consts;

/* the translational part of the derivative (NED, m/s^2): thrust along body -z, drag, the constant parts */
static void translational(double cx, double cy, double cz, double ct, double cd, double vx, double vy, double vz,
                          double qw, double qx, double qy, double qz, double *out)
{
    out[0] = (cx - (ct * 2.0) * (qx * qz + qw * qy)) - cd * vx;
    out[1] = (cy - (ct * 2.0) * (qy * qz - qw * qx)) - cd * vy;
    out[2] = (cz - ct * (1.0 - 2.0 * (qx * qx + qy * qy))) - cd * vz;
}

static void stage(const Consts *k, const double *y, double *out)
{
    /* y = vx vy vz qw qx qy qz wx wy wz */
    const double vx = y[0], vy = y[1], vz = y[2], qw = y[3], qx = y[4], qy = y[5], qz = y[6];
    const double wx = y[7], wy = y[8], wz = y[9];
    const double *j = k->j, *i = k->i;
    double hx = j[0] * wx + j[1] * wy + j[2] * wz;
    double hy = j[3] * wx + j[4] * wy + j[5] * wz;
    double hz = j[6] * wx + j[7] * wy + j[8] * wz;
    double mx = k->mx0 - (wy * hz - wz * hy);
    double my = k->my0 - (wz * hx - wx * hz);
    double mz = k->mz0 - (wx * hy - wy * hx);
    translational(k->cx, k->cy, k->cz, k->ct, k->cd, vx, vy, vz, qw, qx, qy, qz, out);
    out[3] = 0.5 * ((-qx * wx - qy * wy) - qz * wz);
    out[4] = 0.5 * ((qw * wx + qy * wz) - qz * wy);
    out[5] = 0.5 * ((qw * wy - qx * wz) + qz * wx);
    out[6] = 0.5 * ((qw * wz + qx * wy) - qy * wx);
    out[7] = (i[0] * mx + i[1] * my) + i[2] * mz;
    out[8] = (i[3] * mx + i[4] * my) + i[5] * mz;
    out[9] = (i[6] * mx + i[7] * my) + i[8] * mz;
}

/* One free-flight RK4 step of s (13) into o (13), as RigidBody.step's Python stages do it. */
static void rk4_core(const Consts *kp, const double *s, double dt, double *o)
{
    const Consts k = *kp;
    const double h = 0.5 * dt;
    double y[10], a1[10], a2[10], a3[10], a4[10], t[10];
    for (int n = 0; n < 10; n++) y[n] = s[3 + n];
    stage(&k, y, a1);
    for (int n = 0; n < 10; n++) t[n] = y[n] + h * a1[n];
    stage(&k, t, a2);
    double v2x = t[0], v2y = t[1], v2z = t[2];
    for (int n = 0; n < 10; n++) t[n] = y[n] + h * a2[n];
    stage(&k, t, a3);
    double v3x = t[0], v3y = t[1], v3z = t[2];
    for (int n = 0; n < 10; n++) t[n] = y[n] + dt * a3[n];
    stage(&k, t, a4);
    double v4x = t[0], v4y = t[1], v4z = t[2];
    const double w6 = dt / 6.0;
    o[0] = s[0] + w6 * ((s[3] + 2.0 * (v2x + v3x)) + v4x);
    o[1] = s[1] + w6 * ((s[4] + 2.0 * (v2y + v3y)) + v4y);
    o[2] = s[2] + w6 * ((s[5] + 2.0 * (v2z + v3z)) + v4z);
    for (int n = 0; n < 3; n++) o[3 + n] = s[3 + n] + w6 * ((a1[n] + 2.0 * (a2[n] + a3[n])) + a4[n]);
    double q[4];
    for (int n = 0; n < 4; n++) q[n] = s[6 + n] + w6 * ((a1[3 + n] + 2.0 * (a2[3 + n] + a3[3 + n])) + a4[3 + n]);
    const double qn = 1.0 / sqrt(((q[0] * q[0] + q[1] * q[1]) + q[2] * q[2]) + q[3] * q[3]);
    for (int n = 0; n < 4; n++) o[6 + n] = q[n] * qn;
    for (int n = 0; n < 3; n++) o[10 + n] = s[10 + n] + w6 * ((a1[7 + n] + 2.0 * (a2[7 + n] + a3[7 + n])) + a4[7 + n]);
}

/* _rest_on_floor: level, still, heading kept */
static void rest_on_floor(const double *s, double *o)
{
    const double qw = s[6], qz = s[9];
    const double yaw_half = atan2(2.0 * (qw * qz + s[7] * s[8]), 1.0 - 2.0 * (s[8] * s[8] + qz * qz)) * 0.5;
    double r[13] = {s[0], s[1], 0.0, 0.0, 0.0, 0.0, cos(yaw_half), 0.0, 0.0, sin(yaw_half), 0.0, 0.0, 0.0};
    for (int n = 0; n < 13; n++) o[n] = r[n];
}

static int read_list(PyObject *list, double *out, Py_ssize_t n)
{
    if (!PyList_Check(list) || PyList_GET_SIZE(list) != n) {
        PyErr_SetString(PyExc_TypeError, "expected a list of floats of the right length");
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(PyList_GET_ITEM(list, i));
        if (out[i] == -1.0 && PyErr_Occurred()) return -1;
    }
    return 0;
}

#define MAX_ROTORS 16

/* RigidBody.resting: on the floor, and its forces press it down (or just hold it) */
static int resting(const double *s, double thrust, double fz, double wnz, double drag, double inv_m, double g)
{
    if (s[2] < 0.0 || s[5] < 0.0) return 0;
    const double r33 = 1.0 - 2.0 * (s[7] * s[7] + s[8] * s[8]);
    const double down_accel = g + (((-thrust) * r33 + fz) - drag * (s[5] - wnz)) * inv_m;
    return down_accel >= 0.0;
}

/* RigidBody.specific_force_frd: what an ideal accelerometer reads, (acceleration - gravity) in body FRD */
static void specific_force(const double *s, double thrust, double fx, double fy, double fz, double wnx, double wny,
                           double wnz, double drag, double inv_m, double g, double *out)
{
    const double qw = s[6], qx = s[7], qy = s[8], qz = s[9];
    double a[3] = {0.0, 0.0, 0.0};
    if (!resting(s, thrust, fz, wnz, drag, inv_m, g))
        translational((fx + drag * wnx) * inv_m, (fy + drag * wny) * inv_m, g + (fz + drag * wnz) * inv_m,
                      thrust * inv_m, drag * inv_m, s[3], s[4], s[5], qw, qx, qy, qz, a);
    const double ned[3] = {a[0], a[1], a[2] - g};
    qs_rotate_ned_to_body(s + 6, ned, out);
}

/* integrate(state, speeds, commands, nsteps, dt, up, down, kf, arm_x, arm_y, arm_z,
 *           dmx, dmy, dmz, fx, fy, fz, wnx, wny, wnz, drag, inv_m, g, j (list 9), jinv (list 9))
 *   -> (state, speeds, thrust, (mx, my, mz), specific force FRD) of the last step: nsteps (>= 1) of
 *   Simulator.advance_frame's inner loop with a constant disturbance (rotors, moment sum, floor, RK4), and
 *   RigidBody.specific_force_frd at the state reached under that step's inputs (what the IMU samples next;
 *   None where it holds a NaN, whose sign the Python's order picks: the Python computes it then). */
static PyObject *integrate(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 25) {
        PyErr_SetString(PyExc_TypeError, "integrate takes 25 arguments");
        return NULL;
    }
    double s[13], o[13], j[9], ji[9];
    if (read_list(args[0], s, 13) < 0) return NULL;
    if (!PyList_Check(args[1])) { PyErr_SetString(PyExc_TypeError, "speeds must be a list"); return NULL; }
    Py_ssize_t nr = PyList_GET_SIZE(args[1]);
    if (nr < 1 || nr > MAX_ROTORS) { PyErr_SetString(PyExc_ValueError, "1 to 16 rotors"); return NULL; }
    double w[MAX_ROTORS], cmd[MAX_ROTORS], ax[MAX_ROTORS], ay[MAX_ROTORS], az[MAX_ROTORS];
    if (read_list(args[1], w, nr) < 0 || read_list(args[2], cmd, nr) < 0) return NULL;
    long nsteps = PyLong_AsLong(args[3]);
    if (nsteps == -1 && PyErr_Occurred()) return NULL;
    if (nsteps < 1) { PyErr_SetString(PyExc_ValueError, "integrate: nsteps must be at least 1"); return NULL; }
    double c[12];
    const int scalar_at[12] = {4, 5, 6, 7, 11, 12, 13, 14, 15, 16, 17, 18};
    for (int i = 0; i < 12; i++) {
        c[i] = PyFloat_AsDouble(args[scalar_at[i]]);
        if (c[i] == -1.0 && PyErr_Occurred()) return NULL;
    }
    const double dt = c[0], up = c[1], down = c[2], kf = c[3];
    const double dmx = c[4], dmy = c[5], dmz = c[6], fx = c[7], fy = c[8], fz = c[9], wnx = c[10], wny = c[11];
    double tail[4];
    for (int i = 0; i < 4; i++) {
        tail[i] = PyFloat_AsDouble(args[19 + i]);
        if (tail[i] == -1.0 && PyErr_Occurred()) return NULL;
    }
    const double wnz = tail[0], drag = tail[1], inv_m = tail[2], g = tail[3];
    if (read_list(args[8], ax, nr) < 0 || read_list(args[9], ay, nr) < 0 || read_list(args[10], az, nr) < 0) return NULL;
    if (read_list(args[23], j, 9) < 0 || read_list(args[24], ji, 9) < 0) return NULL;

    double thrust = 0.0, mx = 0.0, my = 0.0, mz = 0.0;
    for (long step = 0; step < nsteps; step++) {
        /* RotorSet.advance */
        thrust = 0.0; mx = 0.0; my = 0.0; mz = 0.0;
        for (Py_ssize_t r = 0; r < nr; r++) {
            double wr = cmd[r] + (w[r] - cmd[r]) * (cmd[r] > w[r] ? up : down);
            w[r] = wr;
            double f = (kf * wr) * wr;
            thrust += f;
            mx += ax[r] * f;
            my += ay[r] * f;
            mz += az[r] * f;
        }
        /* Simulator._inputs: rotor moment plus the disturbance moment */
        const double m0 = mx + dmx, m1 = my + dmy, m2 = mz + dmz;
        if (resting(s, thrust, fz, wnz, drag, inv_m, g)) {
            rest_on_floor(s, o);
        } else {
            Consts k = {(fx + drag * wnx) * inv_m, (fy + drag * wny) * inv_m, g + (fz + drag * wnz) * inv_m,
                        thrust * inv_m, drag * inv_m, m0, m1, m2};
            for (int n = 0; n < 9; n++) { k.j[n] = j[n]; k.i[n] = ji[n]; }
            rk4_core(&k, s, dt, o);
            if (o[2] > 0.0) {
                double touched[13];
                for (int n = 0; n < 13; n++) touched[n] = o[n];
                rest_on_floor(touched, o);
            }
        }
        for (int n = 0; n < 13; n++) s[n] = o[n];
        mx = m0; my = m1; mz = m2;
    }
    PyObject *state = qs_list_d(s, 13);
    if (state == NULL) return NULL;
    PyObject *speeds = qs_list_d(w, nr);
    if (speeds == NULL) { Py_DECREF(state); return NULL; }
    double sf[3];  /* at the state reached, under the last step's inputs: Simulator.specific_force_frd's value */
    specific_force(s, thrust, fx, fy, fz, wnx, wny, wnz, drag, inv_m, g, sf);
    if (isnan(sf[0]) || isnan(sf[1]) || isnan(sf[2])) /* which NaN a sum keeps is the compiler's: the Python's */
        return qs_pack(5, state, speeds, qs_d(thrust), qs_f3(mx, my, mz), Py_NewRef(Py_None));
    return qs_pack(5, state, speeds, qs_d(thrust), qs_f3(mx, my, mz), qs_tuple_d(sf, 3));
}

/* rk4(state: list of 13 floats, dt, cx, cy, cz, ct, cd, mx0, my0, mz0, j0..j8, i0..i8) -> list */
static PyObject *rk4(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 28) {
        PyErr_SetString(PyExc_TypeError, "rk4 takes 28 arguments");
        return NULL;
    }
    PyObject *state = args[0];
    if (!PyList_Check(state) || PyList_GET_SIZE(state) != 13) {
        PyErr_SetString(PyExc_TypeError, "state must be a list of 13 floats");
        return NULL;
    }
    double s[13], c[27];
    for (int n = 0; n < 13; n++) {
        s[n] = PyFloat_AsDouble(PyList_GET_ITEM(state, n));
        if (s[n] == -1.0 && PyErr_Occurred()) return NULL;
    }
    for (int n = 0; n < 27; n++) {
        c[n] = PyFloat_AsDouble(args[n + 1]);
        if (c[n] == -1.0 && PyErr_Occurred()) return NULL;
    }
    const double dt = c[0];
    Consts k = {c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8]};
    for (int n = 0; n < 9; n++) { k.j[n] = c[9 + n]; k.i[n] = c[18 + n]; }
    double o[13];
    rk4_core(&k, s, dt, o);
    return qs_list_d(o, 13);
}

/* accel(state, cx, cy, cz, ct, cd) -> (an, ae, ad): the translational part of the derivative */
static PyObject *accel(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 6 || !PyList_Check(args[0]) || PyList_GET_SIZE(args[0]) != 13) {
        PyErr_SetString(PyExc_TypeError, "accel(state: list of 13, cx, cy, cz, ct, cd)");
        return NULL;
    }
    double s[13], c[5];
    for (int n = 0; n < 13; n++) {
        s[n] = PyFloat_AsDouble(PyList_GET_ITEM(args[0], n));
        if (s[n] == -1.0 && PyErr_Occurred()) return NULL;
    }
    for (int n = 0; n < 5; n++) {
        c[n] = PyFloat_AsDouble(args[n + 1]);
        if (c[n] == -1.0 && PyErr_Occurred()) return NULL;
    }
    double a[3];
    translational(c[0], c[1], c[2], c[3], c[4], s[3], s[4], s[5], s[6], s[7], s[8], s[9], a);
    return qs_tuple_d(a, 3);
}

/* rotors(speeds, commands, decay_up, decay_down, kf, arm_x, arm_y, arm_z)
 *   -> (new speeds, thrust, mx, my, mz): RotorSet.advance, in the same order of operations */
static PyObject *rotors(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "rotors takes 8 arguments");
        return NULL;
    }
    PyObject *w = args[0], *cmd = args[1], *axl = args[5], *ayl = args[6], *azl = args[7];
    if (!PyList_Check(w) || !PyList_Check(cmd) || !PyList_Check(axl) || !PyList_Check(ayl) || !PyList_Check(azl)) {
        PyErr_SetString(PyExc_TypeError, "rotors: lists expected");
        return NULL;
    }
    Py_ssize_t n = PyList_GET_SIZE(w);
    if (PyList_GET_SIZE(cmd) != n || PyList_GET_SIZE(axl) != n || PyList_GET_SIZE(ayl) != n || PyList_GET_SIZE(azl) != n) {
        PyErr_SetString(PyExc_ValueError, "rotors: lists of unequal length");
        return NULL;
    }
    const double up = PyFloat_AsDouble(args[2]), down = PyFloat_AsDouble(args[3]), kf = PyFloat_AsDouble(args[4]);
    if (PyErr_Occurred()) return NULL;
    PyObject *speeds = PyList_New(n);
    if (speeds == NULL) return NULL;
    double thrust = 0.0, mx = 0.0, my = 0.0, mz = 0.0;
    for (Py_ssize_t r = 0; r < n; r++) {
        double wr = PyFloat_AsDouble(PyList_GET_ITEM(w, r));
        double c = PyFloat_AsDouble(PyList_GET_ITEM(cmd, r));
        double ax = PyFloat_AsDouble(PyList_GET_ITEM(axl, r));
        double ay = PyFloat_AsDouble(PyList_GET_ITEM(ayl, r));
        double az = PyFloat_AsDouble(PyList_GET_ITEM(azl, r));
        if (PyErr_Occurred()) { Py_DECREF(speeds); return NULL; }
        wr = c + (wr - c) * (c > wr ? up : down);
        PyObject *f_obj = PyFloat_FromDouble(wr);
        if (f_obj == NULL) { Py_DECREF(speeds); return NULL; }
        PyList_SET_ITEM(speeds, r, f_obj);
        double f = (kf * wr) * wr;
        thrust += f;
        mx += ax * f;
        my += ay * f;
        mz += az * f;
    }
    return qs_pack(2, speeds, qs_pack(2, qs_d(thrust), qs_f3(mx, my, mz)));
}

static PyMethodDef methods[] = {
    {"accel", (PyCFunction)(void (*)(void))accel, METH_FASTCALL, "Translational acceleration of the state."},
    {"integrate", (PyCFunction)(void (*)(void))integrate, METH_FASTCALL, "Several physics steps with rotors and floor."},
    {"rotors", (PyCFunction)(void (*)(void))rotors, METH_FASTCALL, "Advance rotor speeds one step; their wrench."},
    {"rk4", (PyCFunction)(void (*)(void))rk4, METH_FASTCALL, "One free-flight RK4 step of the plant's rigid body."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_rk4", "The plant's RK4 step in C.", -1, methods};

PyMODINIT_FUNC PyInit__rk4(void) { return PyModule_Create(&module); }
