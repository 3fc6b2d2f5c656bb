/* What the C twins (common/native.py) share: reading exact, finite floats out of Python sequences and
 * writing them back. Each function's caller returns None, having changed nothing, when a read fails, so
 * the Python reference answers any input that is not plain finite floats. */
#ifndef QUADSITL_NATIVE_H
#define QUADSITL_NATIVE_H
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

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
    if (from < 0 || size < from + n || (whole && size != n)) return 0;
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

#endif
