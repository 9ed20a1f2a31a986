/* _fixed.c -- the bytes of a fixed-layout /mavhealth message in one call (issue 13: recording <= 15 us a step).
 *
 * Why C: the messages of /mavhealth/loe and /mavhealth/state are 26 numbers a step printed with six
 * decimals. Compiled from Python (encode.append_fixed), each number is five list appends of table
 * strings and the message a str join and a UTF-8 encode: about 28k of the recording's 61k instructions
 * a step. Here the same digits are written straight into one buffer (~2k instructions for both).
 *
 *   message(heads, sec, nsec, values, tail) -> bytes
 *       heads: a tuple of bytes, one per value (',"<key>":'); values: a tuple or list of real numbers,
 *       as many as heads; tail: bytes (further '"key":value' members, or b"").
 *       Returns b'{"timestamp":{"sec":<sec>,"nsec":<nsec>}' + head + number ... + (b"," + tail) + b"}",
 *       each number the string '%.6f' % value gives (encode.FixedLayout.message is the reference:
 *       tests/test_mcap_fixed.py requires the same bytes).
 *
 * A number: where |v| < 8192, v*1e6 in floating point is within 2^-21 of the exact product, so rounded
 * to the nearest integer it is the exact product rounded -- what '%.6f' prints -- unless it lies within
 * 1e-4 of a half, where that error could cross it. Those, larger values and NaN/inf take the C library's
 * exact conversion, PyOS_double_to_string(v, 'f', 6, 0), which is what '%.6f' calls. A value that is not
 * a float is converted as '%.6f' converts it (PyFloat_AsDouble: ints, numpy scalars; TypeError or
 * OverflowError otherwise). The sign is kept as '%.6f' keeps it (-0.000000).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define FAST_LIMIT 8192.0  /* encode.FIXED_FAST_LIMIT */
#define STACK_BYTES 2048

typedef struct {
    char *data;
    Py_ssize_t len, cap;
    char stack[STACK_BYTES];
} Buffer;

/* room for `more` bytes; 0, or -1 with MemoryError set */
static int reserve(Buffer *b, Py_ssize_t more)
{
    if (b->len + more <= b->cap)
        return 0;
    Py_ssize_t cap = 2 * b->cap;
    if (cap < b->len + more)
        cap = b->len + more;
    char *data;
    if (b->data == b->stack) {
        data = PyMem_Malloc((size_t)cap);
        if (data != NULL)
            memcpy(data, b->data, (size_t)b->len);
    } else {
        data = PyMem_Realloc(b->data, (size_t)cap);
    }
    if (data == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    b->data = data;
    b->cap = cap;
    return 0;
}

static void put(Buffer *b, const char *s, Py_ssize_t n)  /* after reserve() */
{
    memcpy(b->data + b->len, s, (size_t)n);
    b->len += n;
}

/* the decimal digits of m (no sign); after reserve(20) */
static void put_u64(Buffer *b, unsigned long long m)
{
    char digits[20];
    int k = 20;
    do {
        digits[--k] = (char)('0' + m % 10);
        m /= 10;
    } while (m != 0);
    put(b, digits + k, 20 - k);
}

/* str() of a Python int (sec, nsec; exactly an int: a bool or an int subclass prints otherwise); 0, or -1
 * with an exception set */
static int put_int(Buffer *b, PyObject *obj, const char *what)
{
    if (!PyLong_CheckExact(obj)) {
        PyErr_Format(PyExc_TypeError, "%s: expected an int, got %.100s", what, Py_TYPE(obj)->tp_name);
        return -1;
    }
    long long v = PyLong_AsLongLong(obj);
    if (v == -1 && PyErr_Occurred())
        return -1;
    if (reserve(b, 21) < 0)
        return -1;
    if (v < 0) {
        put(b, "-", 1);
        put_u64(b, 0ULL - (unsigned long long)v);
    } else {
        put_u64(b, (unsigned long long)v);
    }
    return 0;
}

/* head, then '%.6f' % v; 0, or -1 with an exception set */
static int put_number(Buffer *b, const char *head, Py_ssize_t head_len, double v)
{
    if (-FAST_LIMIT < v && v < FAST_LIMIT) {
        double x = v * 1e6;
        double n = nearbyint(x);
        if (fabs(x - n) <= 0.4999) {
            if (reserve(b, head_len + 1 + 4 + 1 + 6) < 0)
                return -1;
            put(b, head, head_len);
            if (v < 0.0 || (v == 0.0 && signbit(v)))
                put(b, "-", 1);
            unsigned long long m = (unsigned long long)fabs(n);
            unsigned long long whole = m / 1000000ULL, decimals = m % 1000000ULL;
            put_u64(b, whole);
            char *p = b->data + b->len;
            p[0] = '.';
            for (int k = 6; k >= 1; k--) {
                p[k] = (char)('0' + decimals % 10);
                decimals /= 10;
            }
            b->len += 7;
            return 0;
        }
    }
    char *s = PyOS_double_to_string(v, 'f', 6, 0, NULL);  /* what '%.6f' calls */
    if (s == NULL)
        return -1;
    Py_ssize_t n = (Py_ssize_t)strlen(s);
    if (reserve(b, head_len + n) < 0) {
        PyMem_Free(s);
        return -1;
    }
    put(b, head, head_len);
    put(b, s, n);
    PyMem_Free(s);
    return 0;
}

static PyObject *fixed_message(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 5) {
        PyErr_Format(PyExc_TypeError, "message() takes 5 arguments (heads, sec, nsec, values, tail), %zd given",
                     nargs);
        return NULL;
    }
    PyObject *heads = args[0], *values = args[3], *tail = args[4];
    if (!PyTuple_Check(heads)) {
        PyErr_Format(PyExc_TypeError, "heads: expected a tuple of bytes, got %.100s", Py_TYPE(heads)->tp_name);
        return NULL;
    }
    if (!PyBytes_Check(tail)) {
        PyErr_Format(PyExc_TypeError, "tail: expected bytes, got %.100s", Py_TYPE(tail)->tp_name);
        return NULL;
    }
    /* a list is copied to a tuple first: a value's __float__ (a numpy scalar's, anyone's) could change it */
    if (PyList_Check(values)) {
        values = PyList_AsTuple(values);
        if (values == NULL)
            return NULL;
    } else if (PyTuple_Check(values)) {
        Py_INCREF(values);
    } else {
        PyErr_Format(PyExc_TypeError, "values: expected a tuple or list, got %.100s", Py_TYPE(values)->tp_name);
        return NULL;
    }
    Py_ssize_t n = PyTuple_GET_SIZE(values);
    if (n != PyTuple_GET_SIZE(heads)) {
        PyErr_Format(PyExc_ValueError, "%zd values expected, got %zd", PyTuple_GET_SIZE(heads), n);
        Py_DECREF(values);
        return NULL;
    }
    Buffer b;
    b.data = b.stack;
    b.len = 0;
    b.cap = STACK_BYTES;
    PyObject *result = NULL;
    static const char open_sec[] = "{\"timestamp\":{\"sec\":", open_nsec[] = ",\"nsec\":";
    put(&b, open_sec, (Py_ssize_t)sizeof open_sec - 1);
    if (put_int(&b, args[1], "sec") < 0)
        goto done;
    if (reserve(&b, (Py_ssize_t)sizeof open_nsec - 1) < 0)
        goto done;
    put(&b, open_nsec, (Py_ssize_t)sizeof open_nsec - 1);
    if (put_int(&b, args[2], "nsec") < 0 || reserve(&b, 1) < 0)
        goto done;
    put(&b, "}", 1);
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *head = PyTuple_GET_ITEM(heads, i);
        if (!PyBytes_Check(head)) {
            PyErr_Format(PyExc_TypeError, "heads[%zd]: expected bytes, got %.100s", i, Py_TYPE(head)->tp_name);
            goto done;
        }
        PyObject *item = PyTuple_GET_ITEM(values, i);
        double v;
        if (PyFloat_CheckExact(item)) {
            v = PyFloat_AS_DOUBLE(item);
        } else {
            v = PyFloat_AsDouble(item);
            if (v == -1.0 && PyErr_Occurred())
                goto done;
        }
        if (put_number(&b, PyBytes_AS_STRING(head), PyBytes_GET_SIZE(head), v) < 0)
            goto done;
    }
    Py_ssize_t tail_len = PyBytes_GET_SIZE(tail);
    if (reserve(&b, tail_len + 2) < 0)
        goto done;
    if (tail_len > 0) {
        put(&b, ",", 1);
        put(&b, PyBytes_AS_STRING(tail), tail_len);
    }
    put(&b, "}", 1);
    result = PyBytes_FromStringAndSize(b.data, b.len);
done:
    if (b.data != b.stack)
        PyMem_Free(b.data);
    Py_DECREF(values);
    return result;
}

static PyMethodDef fixed_methods[] = {
    {"message", (PyCFunction)(void (*)(void))fixed_message, METH_FASTCALL,
     "message(heads, sec, nsec, values, tail) -> bytes: a fixed-layout /mavhealth message (see _fixed.c)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef fixed_module = {
    PyModuleDef_HEAD_INIT, "_fixed",
    "The fixed-layout /mavhealth messages in C (see _fixed.c; used by mavhealth.sinks.mcap.encode).",
    -1, fixed_methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__fixed(void)
{
    return PyModule_Create(&fixed_module);
}
