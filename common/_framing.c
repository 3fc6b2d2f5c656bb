/* MAVLink framing in C for common/fastmav.py: FastPacker.pack's MAVLink 2 frame (trailing zeros trimmed,
 * header, X.25 CRC with the message's CRC extra) and FastParser.parse's scan of a datagram or stream chunk
 * into frames, unknown ids and junk, decoding the types the reader names as its Python decodes them. Byte for
 * byte and object for object what the Python beside it does (tests compare the two); the Python decodes every
 * other type. Optional: without this extension the Python runs. */
#include "_native.h"
#include <stdint.h>

#define STX_V2 0xFD
#define STX_V1 0xFE

/* X.25 (MCRF4XX) CRC, as pymavlink's x25crc accumulates it, a byte at a time through a table of what the
 * bitwise step gives each byte value (crc_table_init fills it at import) */
static uint16_t crc_table[256];

static void crc_table_init(void)
{
    for (int b = 0; b < 256; b++) {
        uint8_t t = (uint8_t)b;
        t ^= (uint8_t)(t << 4);
        crc_table[b] = (uint16_t)(((uint16_t)t << 8) ^ ((uint16_t)t << 3) ^ (t >> 4));
    }
}

static uint16_t crc_x25(const unsigned char *p, Py_ssize_t n, uint16_t crc)
{
    for (Py_ssize_t i = 0; i < n; i++) crc = (uint16_t)((crc >> 8) ^ crc_table[(uint8_t)(p[i] ^ (crc & 0xFF))]);
    return crc;
}

/* frame_v2(payload, seq, system, component, msgid, crc_extra) -> bytes, or None for a payload that is not
 * bytes or a field out of range (the Python then frames it, or its struct.pack raises, as it always did) */
static PyObject *frame_v2(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "frame_v2(payload: bytes, seq, system, component, msgid, crc_extra)");
        return NULL;
    }
    if (!PyBytes_CheckExact(args[0])) Py_RETURN_NONE; /* a bytearray or memoryview: the Python frames it */
    long v[5];
    for (int i = 0; i < 5; i++) {
        if (!PyLong_CheckExact(args[1 + i])) Py_RETURN_NONE;
        v[i] = PyLong_AsLong(args[1 + i]);
        if (v[i] == -1 && PyErr_Occurred()) {
            PyErr_Clear();
            Py_RETURN_NONE;
        }
    }
    long seq = v[0], sys = v[1], comp = v[2], mid = v[3], extra = v[4];
    if (seq < 0 || seq > 255 || sys < 0 || sys > 255 || comp < 0 || comp > 255 || mid < 0 || mid > 0xFFFFFF
        || extra < 0 || extra > 255)
        Py_RETURN_NONE;
    const unsigned char *pl = (const unsigned char *)PyBytes_AS_STRING(args[0]);
    Py_ssize_t n = PyBytes_GET_SIZE(args[0]);
    while (n > 1 && pl[n - 1] == 0) n--; /* MAVLink 2 trims trailing zeros, keeping one byte */
    if (n > 255) Py_RETURN_NONE;
    PyObject *out = PyBytes_FromStringAndSize(NULL, 10 + n + 2);
    if (out == NULL) return NULL;
    unsigned char *o = (unsigned char *)PyBytes_AS_STRING(out);
    o[0] = STX_V2;
    o[1] = (unsigned char)n;
    o[2] = 0;
    o[3] = 0;
    o[4] = (unsigned char)seq;
    o[5] = (unsigned char)sys;
    o[6] = (unsigned char)comp;
    o[7] = (unsigned char)(mid & 0xFF);
    o[8] = (unsigned char)((mid >> 8) & 0xFF);
    o[9] = (unsigned char)((mid >> 16) & 0xFF);
    memcpy(o + 10, pl, (size_t)n);
    unsigned char e = (unsigned char)extra;
    uint16_t crc = crc_x25(&e, 1, crc_x25(o + 1, 9 + n, 0xFFFF));
    o[10 + n] = (unsigned char)(crc & 0xFF);
    o[11 + n] = (unsigned char)(crc >> 8);
    return out;
}

static int append_steal(PyObject *list, PyObject *item)
{
    if (item == NULL) return -1;
    int r = PyList_Append(list, item);
    Py_DECREF(item);
    return r;
}

static PyObject *S_unpack_from, *S_spec, *S_payload, *S_time_usec;

/* a checked frame's payload as FastParser._decode reads it, by the reader's entry for its id in `decoders`:
 * (0, tuple_type, unpacker, size, plan) a fast type: spec.unpack's named tuple (the payload zero-padded to size,
 *     MAVLink 2 trims trailing zeros; plan None: the fields as unpacked, else per field (start, count): count 1
 *     the value, more a tuple of them, as spec.build slices it);
 * (1, Lazy, spec) a lazy type: Lazy(spec, payload) as its __init__ makes it (time_usec: the first 8 bytes, little
 *     endian, zero-padded);
 * (2, skipped) a skipped type: that object. NULL with an exception set on an error. */
static PyObject *decode(PyObject *how, const unsigned char *pl, Py_ssize_t mlen)
{
    if (!PyTuple_CheckExact(how) || PyTuple_GET_SIZE(how) < 2) {
        PyErr_SetString(PyExc_TypeError, "split: a decoder is a tuple (kind, ...)");
        return NULL;
    }
    long kind = PyLong_AsLong(PyTuple_GET_ITEM(how, 0));
    if (kind == -1 && PyErr_Occurred()) return NULL;
    if (kind == 2) return Py_NewRef(PyTuple_GET_ITEM(how, 1));
    PyTypeObject *lazy = kind == 1 && PyTuple_GET_SIZE(how) == 3 && PyType_Check(PyTuple_GET_ITEM(how, 1))
                             ? (PyTypeObject *)PyTuple_GET_ITEM(how, 1) : NULL;
    if (lazy != NULL && !(lazy->tp_flags & Py_TPFLAGS_HEAPTYPE && lazy->tp_alloc == PyType_GenericAlloc
                          && lazy->tp_itemsize == 0 && lazy->tp_dictoffset == 0
                          && lazy->tp_basicsize == (Py_ssize_t)(sizeof(PyObject) + 3 * sizeof(PyObject *)))) {
        PyErr_SetString(PyExc_TypeError, "split: a lazy decoder's class is a plain class of three slots (fastmav.Lazy)");
        return NULL;
    }
    if (lazy != NULL) {
        unsigned long long t = 0;
        for (Py_ssize_t i = 0; i < 8 && i < mlen; i++) t |= (unsigned long long)pl[i] << (8 * i);
        PyObject *obj = lazy->tp_alloc(lazy, 0);
        PyObject *payload = obj ? PyBytes_FromStringAndSize((const char *)pl, mlen) : NULL;
        PyObject *time = payload ? PyLong_FromUnsignedLongLong(t) : NULL;
        int bad = time == NULL || PyObject_SetAttr(obj, S_spec, PyTuple_GET_ITEM(how, 2)) < 0
                  || PyObject_SetAttr(obj, S_payload, payload) < 0 || PyObject_SetAttr(obj, S_time_usec, time) < 0;
        Py_XDECREF(payload);
        Py_XDECREF(time);
        if (bad) {
            Py_XDECREF(obj);
            return NULL;
        }
        return obj;
    }
    if (kind != 0 || PyTuple_GET_SIZE(how) != 5 || !PyType_Check(PyTuple_GET_ITEM(how, 1))) {
        PyErr_SetString(PyExc_TypeError, "split: a decoder is (0, tuple_type, unpacker, size, plan), (1, Lazy, spec) "
                                         "or (2, skipped)");
        return NULL;
    }
    PyTypeObject *type = (PyTypeObject *)PyTuple_GET_ITEM(how, 1);
    PyObject *plan = PyTuple_GET_ITEM(how, 4);
    Py_ssize_t size = PyLong_AsSsize_t(PyTuple_GET_ITEM(how, 3));
    if (size == -1 && PyErr_Occurred()) return NULL;
    if (type == &PyTuple_Type || !PyType_IsSubtype(type, &PyTuple_Type) || size < 0
        || (plan != Py_None && !PyTuple_CheckExact(plan))) { /* (a plain tuple would read as a raw item) */
        PyErr_SetString(PyExc_TypeError, "split: a fast decoder's type, size or plan is not one");
        return NULL;
    }
    Py_ssize_t n = mlen < size ? size : mlen;
    PyObject *buf = PyBytes_FromStringAndSize(NULL, n);
    if (buf == NULL) return NULL;
    memcpy(PyBytes_AS_STRING(buf), pl, (size_t)mlen);
    memset(PyBytes_AS_STRING(buf) + mlen, 0, (size_t)(n - mlen));
    PyObject *flat = PyObject_CallMethodOneArg(PyTuple_GET_ITEM(how, 2), S_unpack_from, buf);
    Py_DECREF(buf);
    if (flat == NULL) return NULL;
    if (!PyTuple_CheckExact(flat)) {
        Py_DECREF(flat);
        PyErr_SetString(PyExc_TypeError, "split: unpack_from gave no tuple");
        return NULL;
    }
    Py_ssize_t fields = plan == Py_None ? PyTuple_GET_SIZE(flat) : PyTuple_GET_SIZE(plan);
    PyObject *out = qs_alloc_subtuple(type, fields);
    if (out != NULL && PyObject_IS_GC(out)) PyObject_GC_UnTrack(out); /* slices are made while it fills */
    for (Py_ssize_t i = 0; out != NULL && i < fields; i++) {
        PyObject *item = NULL;
        if (plan == Py_None) {
            item = Py_NewRef(PyTuple_GET_ITEM(flat, i));
        } else {
            PyObject *f = PyTuple_GET_ITEM(plan, i);
            Py_ssize_t start = -1, count = -1;
            if (PyTuple_CheckExact(f) && PyTuple_GET_SIZE(f) == 2) {
                start = PyLong_AsSsize_t(PyTuple_GET_ITEM(f, 0));
                if (!PyErr_Occurred()) count = PyLong_AsSsize_t(PyTuple_GET_ITEM(f, 1));
            }
            if (PyErr_Occurred() || start < 0 || count < 1 || start > PyTuple_GET_SIZE(flat) - count) {
                if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "split: a plan entry outside the unpacked fields");
            } else {
                item = count == 1 ? Py_NewRef(PyTuple_GET_ITEM(flat, start)) : PyTuple_GetSlice(flat, start, start + count);
            }
        }
        if (item == NULL) Py_CLEAR(out); /* releases the items already in it */
        else PyTuple_SET_ITEM(out, i, item);
    }
    Py_DECREF(flat);
    if (out != NULL && PyObject_IS_GC(out)) PyObject_GC_Track(out);
    return out;
}

/* split(data, stream, crc_extras, decoders) -> (items, stop, raw)
 * items, in order: (0, start, end) junk; (1, msgid) a well-formed frame of an id crc_extras lacks; a frame whose
 * CRC checks, as `decode` reads it when `decoders` has its id, else (2, msgid, payload, start, end). stop: where
 * the scan ended (stream mode: the start of a frame still arriving); raw: how many items are those plain tuples
 * (FastParser.parse reads them). FastParser.parse's loop, the same decisions in the same order. */
static PyObject *split(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 4 || !PyBytes_CheckExact(args[0]) || !PyDict_CheckExact(args[2]) || !PyDict_CheckExact(args[3])) {
        PyErr_SetString(PyExc_TypeError, "split(data: bytes, stream: bool, crc_extras: dict, decoders: dict)");
        return NULL;
    }
    PyObject *decoders = args[3];
    Py_ssize_t raw = 0;
    const unsigned char *d = (const unsigned char *)PyBytes_AS_STRING(args[0]);
    const Py_ssize_t n = PyBytes_GET_SIZE(args[0]);
    const int stream = PyObject_IsTrue(args[1]);
    if (stream < 0) return NULL;
    PyObject *extras = args[2];
    PyObject *items = PyList_New(0);
    if (items == NULL) return NULL;
    Py_ssize_t pos = 0, junk = -1;
#define JUNK_HERE() do { if (junk < 0) junk = pos; pos++; } while (0)
#define JUNK_UNTIL(P) do { \
        if (junk >= 0) { \
            if (append_steal(items, qs_pack(3, PyLong_FromLong(0), PyLong_FromSsize_t(junk), PyLong_FromSsize_t(P))) < 0) goto fail; \
            raw++; \
            junk = -1; \
        } \
    } while (0)
    while (pos < n) {
        const unsigned char b0 = d[pos];
        Py_ssize_t head;
        if (b0 == STX_V2) head = 10;
        else if (b0 == STX_V1) head = 6;
        else { JUNK_HERE(); continue; }
        if (pos + head > n) {
            if (stream) break; /* the rest of the header is still to come */
            JUNK_HERE();
            continue;
        }
        const Py_ssize_t mlen = d[pos + 1];
        Py_ssize_t end;
        long mid;
        if (b0 == STX_V2) {
            end = pos + 12 + mlen + ((d[pos + 2] & 0x01) ? 13 : 0);
            mid = (long)d[pos + 7] | ((long)d[pos + 8] << 8) | ((long)d[pos + 9] << 16);
        } else {
            end = pos + 8 + mlen;
            mid = d[pos + 5];
        }
        if (end > n) {
            if (stream) break; /* the rest of the frame is still to come */
            JUNK_HERE(); /* a datagram holds whole frames: this start byte was junk */
            continue;
        }
        const Py_ssize_t crc_end = pos + head + mlen;
        PyObject *key = PyLong_FromLong(mid);
        if (key == NULL) goto fail;
        PyObject *extra = PyDict_GetItemWithError(extras, key); /* borrowed */
        Py_DECREF(key);
        if (extra == NULL) {
            if (PyErr_Occurred()) goto fail;
            /* no CRC extra to check it by: believe it only if another frame (or the end) follows */
            if (end == n || d[end] == STX_V1 || d[end] == STX_V2) {
                JUNK_UNTIL(pos);
                if (append_steal(items, qs_pack(2, PyLong_FromLong(1), PyLong_FromLong(mid))) < 0) goto fail;
                raw++;
                pos = end;
            } else {
                JUNK_HERE();
            }
            continue;
        }
        long ex = PyLong_AsLong(extra);
        if (ex == -1 && PyErr_Occurred()) goto fail;
        unsigned char e = (unsigned char)(ex & 0xFF);
        uint16_t crc = crc_x25(&e, 1, crc_x25(d + pos + 1, crc_end - pos - 1, 0xFFFF));
        uint16_t wire = (uint16_t)(d[crc_end] | (d[crc_end + 1] << 8));
        if (crc != wire) {
            JUNK_HERE(); /* resynchronise on the next start byte */
            continue;
        }
        JUNK_UNTIL(pos);
        key = PyLong_FromLong(mid);
        if (key == NULL) goto fail;
        PyObject *how = PyDict_GetItemWithError(decoders, key);
        Py_XINCREF(how); /* held: a decoder's call (the unpacker's) may run code that changes the dict */
        Py_DECREF(key);
        if (how == NULL && PyErr_Occurred()) goto fail;
        if (how != NULL) {
            int rc = append_steal(items, decode(how, d + pos + head, mlen));
            Py_DECREF(how);
            if (rc < 0) goto fail;
        } else {
            if (append_steal(items, qs_pack(5, PyLong_FromLong(2), PyLong_FromLong(mid),
                                            PyBytes_FromStringAndSize((const char *)(d + pos + head), mlen),
                                            PyLong_FromSsize_t(pos), PyLong_FromSsize_t(end))) < 0)
                goto fail;
            raw++;
        }
        pos = end;
    }
    JUNK_UNTIL(pos);
#undef JUNK_HERE
#undef JUNK_UNTIL
    return qs_pack(3, items, PyLong_FromSsize_t(pos), PyLong_FromSsize_t(raw));
fail:
    Py_DECREF(items);
    return NULL;
}

static PyMethodDef methods[] = {
    {"frame_v2", (PyCFunction)(void (*)(void))frame_v2, METH_FASTCALL,
     "A MAVLink 2 frame of a packed payload (trailing zeros trimmed), or None for a field out of range."},
    {"split", (PyCFunction)(void (*)(void))split, METH_FASTCALL,
     "A datagram's frames (decoded where the reader says how), unknown ids and junk, in order; where the scan stopped; how many items are plain tuples."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_framing", "MAVLink framing in C.", -1, methods};

PyMODINIT_FUNC PyInit__framing(void)
{
    crc_table_init();
    S_unpack_from = PyUnicode_InternFromString("unpack_from");
    S_spec = PyUnicode_InternFromString("spec");
    S_payload = PyUnicode_InternFromString("payload");
    S_time_usec = PyUnicode_InternFromString("time_usec");
    if (S_unpack_from == NULL || S_spec == NULL || S_payload == NULL || S_time_usec == NULL) return NULL;
    return PyModule_Create(&module);
}
