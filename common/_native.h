/* What the C twins (common/native.py) share: reading exact, finite floats out of Python sequences, writing
 * them back, and building the results without Py_BuildValue. Each function's caller returns None, having
 * changed nothing, when a read fails, so the Python reference answers any input that is not plain finite floats. */
#ifndef QUADSITL_NATIVE_H
#define QUADSITL_NATIVE_H
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdarg.h>

/* items from..from+n-1 of a tuple or list (n items exactly when whole), as exact finite floats; 0 otherwise */
static inline int qs_floats_at(PyObject *seq, double *out, Py_ssize_t n, Py_ssize_t from, int whole)
{
    PyObject **items;
    Py_ssize_t size;
    if (PyTuple_CheckExact(seq)) {
        size = PyTuple_GET_SIZE(seq);
        items = &PyTuple_GET_ITEM(seq, 0);
    } else if (PyList_CheckExact(seq)) {
        size = PyList_GET_SIZE(seq);
        items = ((PyListObject *)seq)->ob_item;
    } else {
        return 0;
    }
    if (from < 0 || n < 0 || from > size - n || (whole && size != n)) return 0; /* from + n could overflow */
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *o = items[from + i];
        if (!PyFloat_CheckExact(o)) return 0;
        out[i] = PyFloat_AS_DOUBLE(o);
        if (!isfinite(out[i])) return 0;
    }
    return 1;
}

/* a tuple or list of exactly n exact, finite floats */
static inline int qs_floats(PyObject *seq, double *out, Py_ssize_t n) { return qs_floats_at(seq, out, n, 0, 1); }

/* an exact, finite float */
static inline int qs_float(PyObject *o, double *out)
{
    if (!PyFloat_CheckExact(o)) return 0;
    *out = PyFloat_AS_DOUBLE(o);
    return isfinite(*out);
}

/* an exact Python int as a long long; 0 when it is not one or does not fit */
static inline int qs_int64(PyObject *o, long long *out)
{
    if (!PyLong_CheckExact(o)) return 0;
    int overflow;
    *out = PyLong_AsLongLongAndOverflow(o, &overflow);
    if (overflow) return 0;
    if (*out == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        return 0;
    }
    return 1;
}

static inline int qs_all_finite(const double *v, int n)
{
    for (int i = 0; i < n; i++) {
        if (!isfinite(v[i])) return 0;
    }
    return 1;
}

/* list[i] = v[i] for i < n (a list of at least n items); -1 on a memory error */
static inline int qs_store(PyObject *list, const double *v, Py_ssize_t n)
{
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (f == NULL) return -1;
        PyList_SetItem(list, i, f); /* steals f, releases the old item */
    }
    return 0;
}

/* What the results are built of, without Py_BuildValue (which reads its format string on every call).
 * qs_pack / qs_make steal each item as Py_BuildValue's "N" does: NULL (an exception set) if an item is NULL
 * or memory runs out, every item then released; so an item may be made in the call's own arguments. */
static inline PyObject *qs_vfill(PyObject *out, Py_ssize_t n, va_list ap)
{
    int bad = out == NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *o = va_arg(ap, PyObject *);
        if (o == NULL) bad = 1;
        if (bad) Py_XDECREF(o);
        else PyTuple_SET_ITEM(out, i, o);
    }
    if (bad) {
        Py_XDECREF(out); /* releases the items already in it */
        return NULL;
    }
    return out;
}

/* a tuple of the n items given */
static inline PyObject *qs_pack(Py_ssize_t n, ...)
{
    va_list ap;
    va_start(ap, n);
    PyObject *out = qs_vfill(PyTuple_New(n), n, ap);
    va_end(ap);
    return out;
}

/* an instance of the tuple subclass cls with n empty items, as tuple's own tp_new allocates one for a subclass
 * (a tuple's hash cache, Python 3.14 on, starts unset: tp_alloc zero-fills it); fill every item before anything
 * else runs, or untrack it from the GC meanwhile */
static inline PyObject *qs_alloc_subtuple(PyTypeObject *cls, Py_ssize_t n)
{
    PyObject *out = cls->tp_alloc(cls, n);
#if PY_VERSION_HEX >= 0x030E0000
    if (out != NULL) ((PyTupleObject *)out)->ob_hash = -1;
#endif
    return out;
}

/* tuple.__new__(cls, (items...)) for a tuple subclass cls (a namedtuple, without its Python-level __new__), made
 * as tuple's own tp_new makes a subclass instance but without the intermediate tuple it copies from (the items
 * all exist before it is allocated) */
static inline PyObject *qs_make(PyObject *cls, Py_ssize_t n, ...)
{
    va_list ap;
    va_start(ap, n);
    PyObject *out = qs_vfill(qs_alloc_subtuple((PyTypeObject *)cls, n), n, ap);
    va_end(ap);
    return out;
}

#define qs_d PyFloat_FromDouble

/* a list (list != 0) or tuple of n floats */
static inline PyObject *qs_seq_d(int list, const double *v, Py_ssize_t n)
{
    PyObject *out = list ? PyList_New(n) : PyTuple_New(n);
    if (out == NULL) return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (f == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        if (list) PyList_SET_ITEM(out, i, f);
        else PyTuple_SET_ITEM(out, i, f);
    }
    return out;
}

static inline PyObject *qs_tuple_d(const double *v, Py_ssize_t n) { return qs_seq_d(0, v, n); }
static inline PyObject *qs_list_d(const double *v, Py_ssize_t n) { return qs_seq_d(1, v, n); }

/* (a, b, c) */
static inline PyObject *qs_f3(double a, double b, double c) { return qs_pack(3, qs_d(a), qs_d(b), qs_d(c)); }

/* common/rotation.py quat_multiply(a, b): the Hamilton product, summed left to right as the Python does */
static inline void qs_quat_multiply(const double *a, const double *b, double *out)
{
    const double aw = a[0], ax = a[1], ay = a[2], az = a[3], bw = b[0], bx = b[1], by = b[2], bz = b[3];
    out[0] = ((aw * bw - ax * bx) - ay * by) - az * bz;
    out[1] = ((aw * bx + ax * bw) + ay * bz) - az * by;
    out[2] = ((aw * by - ax * bz) + ay * bw) + az * bx;
    out[3] = ((aw * bz + ax * by) - ay * bx) + az * bw;
}

/* common/rotation.py quat_from_rotation_vector(rx, ry, rz): a rotation by |r| about r / |r|, normalised
 * (1, r / 2) below 1e-12 rad; 0 when |r| is not finite (math.sin raises for inf; NaN is refused too) */
static inline int qs_quat_from_rotation_vector(double rx, double ry, double rz, double *out)
{
    const double angle = sqrt((rx * rx + ry * ry) + rz * rz);
    if (!isfinite(angle)) return 0;
    if (angle < 1e-12) {
        const double u[4] = {1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz};
        const double norm = sqrt(((u[0] * u[0] + u[1] * u[1]) + u[2] * u[2]) + u[3] * u[3]);
        for (int j = 0; j < 4; j++) out[j] = u[j] / norm; /* u[0] is 1: never the zero quaternion */
    } else {
        const double k = sin(0.5 * angle) / angle;
        out[0] = cos(0.5 * angle);
        out[1] = rx * k;
        out[2] = ry * k;
        out[3] = rz * k;
    }
    return 1;
}

/* common/rotation.py rotate_body_to_ned(q, v): R(q) v, each row summed left to right as the Python does */
static inline void qs_rotate_body_to_ned(const double *q, const double *v, double *out)
{
    const double w = q[0], x = q[1], y = q[2], z = q[3], vx = v[0], vy = v[1], vz = v[2];
    const double o0 = ((1.0 - 2.0 * (y * y + z * z)) * vx + 2.0 * (x * y - w * z) * vy) + 2.0 * (x * z + w * y) * vz;
    const double o1 = (2.0 * (x * y + w * z) * vx + (1.0 - 2.0 * (x * x + z * z)) * vy) + 2.0 * (y * z - w * x) * vz;
    const double o2 = (2.0 * (x * z - w * y) * vx + 2.0 * (y * z + w * x) * vy) + (1.0 - 2.0 * (x * x + y * y)) * vz;
    out[0] = o0;
    out[1] = o1;
    out[2] = o2;
}

/* common/rotation.py rotate_ned_to_body(q, v): R(q)^T v, the same way */
static inline void qs_rotate_ned_to_body(const double *q, const double *v, double *out)
{
    const double w = q[0], x = q[1], y = q[2], z = q[3], vx = v[0], vy = v[1], vz = v[2];
    const double o0 = ((1.0 - 2.0 * (y * y + z * z)) * vx + 2.0 * (x * y + w * z) * vy) + 2.0 * (x * z - w * y) * vz;
    const double o1 = (2.0 * (x * y - w * z) * vx + (1.0 - 2.0 * (x * x + z * z)) * vy) + 2.0 * (y * z + w * x) * vz;
    const double o2 = (2.0 * (x * z + w * y) * vx + 2.0 * (y * z - w * x) * vy) + (1.0 - 2.0 * (x * x + y * y)) * vz;
    out[0] = o0;
    out[1] = o1;
    out[2] = o2;
}

#endif
