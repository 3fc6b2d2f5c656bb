/* The plant's IMU and odometry measurements in C: Imu.measure with Sensor._walk and quantize, and
 * Odometry.measure (plant/sensors.py), on the normals Normals has already drawn. The same operations in
 * the same order, so both give bit-identical samples and leave the same random streams; build flags forbid
 * FMA contraction and builtin math.
 *
 * Only a fast path: it returns None, having changed nothing, whenever the Python might answer otherwise (an
 * input that is not a float, a value that is not finite, where round() raises; fewer normals left in the
 * block than the sample needs, where Normals draws the next block); the caller then runs its Python code. */
#include "_native.h"

/* quantize(value, step): round(value / step) * step (round half to even; round() returns an int, so -0.5..0
 * gives +0.0), or value for step <= 0 */
static int quantize(double value, double step, double *out)
{
    if (!(step > 0.0)) {
        *out = value;
        return 1;
    }
    double x = value / step;
    if (!isfinite(x)) return 0; /* round() raises on NaN and inf */
    double r = rint(x);
    if (r == 0.0) r = 0.0; /* round() gives the int 0: no negative zero */
    *out = r * step;
    return 1;
}

/* imu_measure(normals, pos, accel_bias, gyro_bias, accel_walk, gyro_walk, sample_dt_s, accel_std, accel_q,
 *             gyro_std, gyro_q, specific_force_frd, state) -> (pos, accel_frd, gyro_frd) or None
 * normals: Normals.buf (a list of floats), pos: Normals.pos; the bias lists are walked in place */
static PyObject *imu_measure(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 13) {
        PyErr_SetString(PyExc_TypeError, "imu_measure takes 13 arguments");
        return NULL;
    }
    PyObject *buf = args[0], *abias = args[2], *gbias = args[3];
    if (!PyList_CheckExact(buf) || !PyLong_CheckExact(args[1]) || !PyList_CheckExact(abias) || !PyList_CheckExact(gbias))
        Py_RETURN_NONE;
    Py_ssize_t pos = PyLong_AsSsize_t(args[1]);
    if (pos == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    double ab[3], gb[3], wa, wg, dt, sa, qa, sg, qg, f[3], w[3];
    if (!qs_floats(abias, ab, 3) || !qs_floats(gbias, gb, 3) || !qs_float(args[4], &wa) || !qs_float(args[5], &wg)
        || !qs_float(args[6], &dt) || !qs_float(args[7], &sa) || !qs_float(args[8], &qa) || !qs_float(args[9], &sg)
        || !qs_float(args[10], &qg) || !qs_floats_at(args[11], f, 3, 0, 0) || !qs_floats_at(args[12], w, 3, 10, 0))
        Py_RETURN_NONE;
    const Py_ssize_t need = (wa > 0.0 ? 3 : 0) + (wg > 0.0 ? 3 : 0) + 6;
    double n[12];
    if (!qs_floats_at(buf, n, need, pos, 0)) Py_RETURN_NONE; /* the block runs out: Normals draws the next one */
    int k = 0;
    if (wa > 0.0) { /* Sensor._walk */
        double s = wa * sqrt(dt);
        for (int i = 0; i < 3; i++) ab[i] = ab[i] + s * n[k++];
    }
    if (wg > 0.0) {
        double s = wg * sqrt(dt);
        for (int i = 0; i < 3; i++) gb[i] = gb[i] + s * n[k++];
    }
    double acc[3], gyr[3];
    for (int i = 0; i < 3; i++) {
        if (!quantize((f[i] + ab[i]) + sa * n[k + i], qa, &acc[i])) Py_RETURN_NONE;
        if (!quantize((w[i] + gb[i]) + sg * n[k + 3 + i], qg, &gyr[i])) Py_RETURN_NONE;
    }
    for (int i = 0; i < 3; i++) {
        if (!isfinite(ab[i]) || !isfinite(gb[i]) || !isfinite(acc[i]) || !isfinite(gyr[i])) Py_RETURN_NONE;
    }
    if (qs_store(abias, ab, 3) < 0 || qs_store(gbias, gb, 3) < 0) return NULL;
    return qs_pack(3, PyLong_FromSsize_t(pos + need), qs_tuple_d(acc, 3), qs_tuple_d(gyr, 3));
}

/* odometry_measure(normals, pos, state, position_std, position_q, attitude_std, velocity_std, rate_std)
 *   -> (pos, position_ned, quat_wxyz, velocity_frd, rates_frd) or None: Odometry.measure on 12 drawn normals
 * (position noise and quantization; the attitude turned by a noise rotation vector, quat_multiply with
 * quat_from_rotation_vector; the velocity in body axes, rotate_ned_to_body, with noise; the rates with noise) */
static PyObject *odometry_measure(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "odometry_measure takes 8 arguments");
        return NULL;
    }
    PyObject *buf = args[0];
    if (!PyList_CheckExact(buf) || !PyLong_CheckExact(args[1])) Py_RETURN_NONE;
    Py_ssize_t pos = PyLong_AsSsize_t(args[1]);
    if (pos == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    double s[13], sp, qp, sa, sv, sr, n[12];
    if (!qs_floats_at(args[2], s, 13, 0, 0) || !qs_float(args[3], &sp) || !qs_float(args[4], &qp) || !qs_float(args[5], &sa)
        || !qs_float(args[6], &sv) || !qs_float(args[7], &sr))
        Py_RETURN_NONE;
    if (!qs_floats_at(buf, n, 12, pos, 0)) Py_RETURN_NONE; /* the block runs out: Normals draws the next one */
    double p[3], q[4] = {s[6], s[7], s[8], s[9]}, v[3], w[3];
    for (int i = 0; i < 3; i++) {
        if (!quantize(s[i] + sp * n[i], qp, &p[i])) Py_RETURN_NONE;
    }
    if (sa > 0.0) { /* q * quat_from_rotation_vector(sa n3, sa n4, sa n5) */
        double b[4], truth[4] = {q[0], q[1], q[2], q[3]};
        if (!qs_quat_from_rotation_vector(sa * n[3], sa * n[4], sa * n[5], b)) Py_RETURN_NONE;
        qs_quat_multiply(truth, b, q);
    }
    qs_rotate_ned_to_body(s + 6, s + 3, v); /* the true NED velocity in body axes, then the noise */
    for (int i = 0; i < 3; i++) v[i] = v[i] + sv * n[6 + i];
    for (int i = 0; i < 3; i++) w[i] = s[10 + i] + sr * n[9 + i];
    if (!qs_all_finite(p, 3) || !qs_all_finite(q, 4) || !qs_all_finite(v, 3) || !qs_all_finite(w, 3)) Py_RETURN_NONE;
    return qs_pack(5, PyLong_FromSsize_t(pos + 12), qs_tuple_d(p, 3), qs_tuple_d(q, 4), qs_tuple_d(v, 3), qs_tuple_d(w, 3));
}

static PyMethodDef methods[] = {
    {"imu_measure", (PyCFunction)(void (*)(void))imu_measure, METH_FASTCALL,
     "One IMU sample from drawn normals, biases walked in place; None where the Python must answer."},
    {"odometry_measure", (PyCFunction)(void (*)(void))odometry_measure, METH_FASTCALL,
     "One odometry (motion capture) sample from drawn normals; None where the Python must answer."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_sensing", "The plant's IMU and odometry measurements in C.", -1, methods};

PyMODINIT_FUNC PyInit__sensing(void) { return PyModule_Create(&module); }
