/* The plant's ground-truth message in C: WireEncoder.ground_truth's HIL_STATE_QUATERNION payload
 * (plant/wire.py, with Home.to_geodetic and wire_int), the same arithmetic in the same order and the same
 * bytes as struct packs them; the Python frames it. Build flags forbid FMA contraction and builtin math.
 *
 * Only a fast path: it returns None whenever the Python might answer otherwise (an input that is not a
 * finite float, where round() raises; a value out of a field's range, where struct raises). */
#include "_native.h"
#include <float.h>
#include <stdint.h>

static const double RAD_TO_DEG = 180.0 / 3.141592653589793; /* math.degrees' factor */

static void put_u16(unsigned char *p, uint16_t v) { p[0] = (unsigned char)v; p[1] = (unsigned char)(v >> 8); }
static void put_u32(unsigned char *p, uint32_t v)
{
    for (int i = 0; i < 4; i++) p[i] = (unsigned char)(v >> (8 * i));
}
static void put_u64(unsigned char *p, uint64_t v)
{
    for (int i = 0; i < 8; i++) p[i] = (unsigned char)(v >> (8 * i));
}

/* struct's 'f': the nearest float; 0 where struct raises (too large for a float) */
static int put_f32(unsigned char *p, double x)
{
    float y = (float)x;
    if (isinf(y) && !isinf(x)) return 0;
    uint32_t bits;
    memcpy(&bits, &y, 4);
    put_u32(p, bits);
    return 1;
}

/* Python's round(x) for a finite float: half to even, as an integer value (no negative zero) */
static double py_round(double x)
{
    double r = rint(x);
    return r == 0.0 ? 0.0 : r;
}

/* common/mav.py wire_int(value, lo, hi): NaN 0, clamped, else round(value) */
static double wire_int(double v, double lo, double hi)
{
    if (v != v) return 0.0;
    return v < lo ? lo : v > hi ? hi : py_round(v);
}

/* state_quaternion_payload(time_us, state, specific_force_frd, geo) -> bytes or None
 * geo: (lat_deg, lon_deg, alt_m, r_north, r_east) of the home (Home._radii) */
static PyObject *state_quaternion_payload(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "state_quaternion_payload(time_us, state, specific_force_frd, geo)");
        return NULL;
    }
    if (!PyLong_CheckExact(args[0])) Py_RETURN_NONE;
    unsigned long long t = PyLong_AsUnsignedLongLong(args[0]);
    if (t == (unsigned long long)-1 && PyErr_Occurred()) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    double s[13], f[3], geo[5];
    if (!qs_floats_at(args[1], s, 13, 0, 0) || !qs_floats_at(args[2], f, 3, 0, 0) || !qs_floats(args[3], geo, 5))
        Py_RETURN_NONE;
    /* Home.to_geodetic */
    double lat = geo[0] + (s[0] / geo[3]) * RAD_TO_DEG;
    double lon = geo[1] + (s[1] / geo[4]) * RAD_TO_DEG;
    double alt = geo[2] - s[2];
    double speed = sqrt((pow(s[3], 2.0) + pow(s[4], 2.0)) + pow(s[5], 2.0)) * 100.0;
    const double mg = 1000.0 / 9.80665;
    double ilat = lat * 1e7, ilon = lon * 1e7, ialt = alt * 1000.0;
    if (!isfinite(ilat) || !isfinite(ilon) || !isfinite(ialt) || !isfinite(speed)) Py_RETURN_NONE;
    ilat = py_round(ilat);
    ilon = py_round(ilon);
    ialt = py_round(ialt);
    const double i32_lo = -2147483648.0, i32_hi = 2147483647.0;
    if (ilat < i32_lo || ilat > i32_hi || ilon < i32_lo || ilon > i32_hi || ialt < i32_lo || ialt > i32_hi)
        Py_RETURN_NONE; /* struct's 'i' raises */
    double sp = py_round(speed);
    sp = 65535.0 < sp ? 65535.0 : sp; /* min(round(speed), 65535) */
    double h[6] = {wire_int(s[3] * 100.0, -32767.0, 32767.0), wire_int(s[4] * 100.0, -32767.0, 32767.0),
                   wire_int(s[5] * 100.0, -32767.0, 32767.0), wire_int(f[0] * mg, -32767.0, 32767.0),
                   wire_int(f[1] * mg, -32767.0, 32767.0), wire_int(f[2] * mg, -32767.0, 32767.0)};
    unsigned char p[64];
    put_u64(p, (uint64_t)t);
    for (int i = 0; i < 4; i++) {
        if (!put_f32(p + 8 + 4 * i, s[6 + i])) Py_RETURN_NONE;
    }
    for (int i = 0; i < 3; i++) {
        if (!put_f32(p + 24 + 4 * i, s[10 + i])) Py_RETURN_NONE;
    }
    put_u32(p + 36, (uint32_t)(int32_t)ilat);
    put_u32(p + 40, (uint32_t)(int32_t)ilon);
    put_u32(p + 44, (uint32_t)(int32_t)ialt);
    for (int i = 0; i < 3; i++) put_u16(p + 48 + 2 * i, (uint16_t)(int16_t)h[i]);
    put_u16(p + 54, (uint16_t)sp);
    put_u16(p + 56, (uint16_t)sp);
    for (int i = 0; i < 3; i++) put_u16(p + 58 + 2 * i, (uint16_t)(int16_t)h[3 + i]);
    return PyBytes_FromStringAndSize((const char *)p, 64);
}

static PyMethodDef methods[] = {
    {"state_quaternion_payload", (PyCFunction)(void (*)(void))state_quaternion_payload, METH_FASTCALL,
     "HIL_STATE_QUATERNION's payload of the true state, or None where the Python must answer."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_wire", "The plant's ground-truth message in C.", -1,
                                    methods};

PyMODINIT_FUNC PyInit__wire(void) { return PyModule_Create(&module); }
