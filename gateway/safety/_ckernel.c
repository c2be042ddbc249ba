/* The safety filter's hot kernels compiled: `gateway.safety.prediction.CommandWindow.prior`'s sweep in C.
 *
 * The pure-Python code in gateway/safety/prediction.py is the reference: this file does the same operations
 * in the same order on IEEE doubles, built without fast-math and without floating-point contraction (no
 * fused multiply-add), so both give the same bits (tests/test_safety_compiled.py compares them on random
 * windows and times, NaN, inf and extremes included). Change one, change the other.
 *
 * prior(sent, now_s, state_age_s, latency_s) -> None (no command), a 4-tuple of floats (velocity_level,
 *   position_level, deviation_s, deviation_s2), or NotImplemented when an input is not what the sweep
 *   handles (an argument or entry not an exact float, an entry not an exact 2-tuple): the caller then runs
 *   the Python code. `sent` is the window's deque of (t_s, value) tuples, oldest first. Raises what the
 *   Python code raises: ZeroDivisionError when a level's divisor is 0.0, ValueError when no command is a
 *   candidate at some instant (only with a negative latency).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

#if defined(__FAST_MATH__)
#error "build without -ffast-math: the compiled kernels must equal the Python ones"
#endif
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("fp-contract=off")
#endif
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#endif

#define STACK_N 512

static PyObject *prior(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "prior(sent, now_s, state_age_s, latency_s)");
        return NULL;
    }
    PyObject *sent = args[0];
    if (!PyFloat_CheckExact(args[1]) || !PyFloat_CheckExact(args[2]) || !PyFloat_CheckExact(args[3]))
        Py_RETURN_NOTIMPLEMENTED;
    double now = PyFloat_AS_DOUBLE(args[1]), age = PyFloat_AS_DOUBLE(args[2]), lat = PyFloat_AS_DOUBLE(args[3]);
    Py_ssize_t total = PySequence_Size(sent);
    if (total < 0)
        return NULL;
    if (total == 0)
        Py_RETURN_NONE;
    double start = now - age, end = now + lat;
    double horizon = end - start;
    if (horizon <= 0.0) {                          /* PriorCommand.steady(sent[-1][1]) */
        PyObject *last = PySequence_GetItem(sent, total - 1);
        if (last == NULL)
            return NULL;
        if (!PyTuple_CheckExact(last) || PyTuple_GET_SIZE(last) != 2 || !PyFloat_CheckExact(PyTuple_GET_ITEM(last, 1))) {
            Py_DECREF(last);
            Py_RETURN_NOTIMPLEMENTED;
        }
        double v = PyFloat_AS_DOUBLE(PyTuple_GET_ITEM(last, 1));
        Py_DECREF(last);
        return Py_BuildValue("(dddd)", v, v, 0.0, 0.0);
    }
    double cut = start - lat;
    /* the newest entries back to the first sent at or before `cut`: n of them, oldest first below */
    double stack[5 * STACK_N + 1];
    double *buf = stack;
    Py_ssize_t cap = STACK_N, n = 0;
    double *ts = NULL, *vs = NULL;
    double *heap = NULL;
    /* first pass into a scratch area (newest first), sized as we go */
    double *rt = stack, *rv = stack + STACK_N;
    for (Py_ssize_t k = total - 1; k >= 0; k--) {
        PyObject *e = PySequence_GetItem(sent, k);
        if (e == NULL) {
            PyMem_Free(heap);
            return NULL;
        }
        if (!PyTuple_CheckExact(e) || PyTuple_GET_SIZE(e) != 2 || !PyFloat_CheckExact(PyTuple_GET_ITEM(e, 0))
                || !PyFloat_CheckExact(PyTuple_GET_ITEM(e, 1))) {
            Py_DECREF(e);
            PyMem_Free(heap);
            Py_RETURN_NOTIMPLEMENTED;
        }
        double t = PyFloat_AS_DOUBLE(PyTuple_GET_ITEM(e, 0)), v = PyFloat_AS_DOUBLE(PyTuple_GET_ITEM(e, 1));
        Py_DECREF(e);
        if (n == cap) {
            Py_ssize_t ncap = cap * 4;
            double *nh = PyMem_Malloc(sizeof(double) * (size_t)(2 * ncap));
            if (nh == NULL) {
                PyMem_Free(heap);
                return PyErr_NoMemory();
            }
            memcpy(nh, rt, sizeof(double) * (size_t)n);
            memcpy(nh + ncap, rv, sizeof(double) * (size_t)n);
            PyMem_Free(heap);
            heap = nh;
            rt = nh;
            rv = nh + ncap;
            cap = ncap;
        }
        rt[n] = t;
        rv[n] = v;
        n++;
        if (t <= cut)
            break;
    }
    /* work arrays: sends[n + 1], values[n], expiries[n], two index queues [n] */
    double *work = NULL;
    if (n <= STACK_N && heap == NULL) {
        /* rt/rv live in stack[0 .. 2 STACK_N): copy them out of the way, then lay out the arrays */
        work = stack + 2 * STACK_N;          /* 3 STACK_N + 1 doubles left: sends, values, expiries */
    } else {
        work = PyMem_Malloc(sizeof(double) * (size_t)(3 * n + 1));
        if (work == NULL) {
            PyMem_Free(heap);
            return PyErr_NoMemory();
        }
    }
    ts = work;
    vs = work + n + 1;
    double *ex = work + 2 * n + 1;
    for (Py_ssize_t k = 0; k < n; k++) {
        ts[k] = rt[n - 1 - k];
        vs[k] = rv[n - 1 - k];
    }
    for (Py_ssize_t k = 0; k + 1 < n; k++)
        ex[k] = ts[k + 1] + lat;
    ex[n - 1] = INFINITY;
    ts[n] = INFINITY;
    /* the index queues reuse the scratch area rt/rv (no longer needed): Py_ssize_t fits a double's slot */
    Py_ssize_t *qmax = (Py_ssize_t *)rt, *qmin = (Py_ssize_t *)rv;
    Py_ssize_t hmax = 0, tmax = 0, hmin = 0, tmin = 0;
    qmax[tmax++] = 0;
    qmin[tmin++] = 0;
    double mean1 = 0.0, mean2 = 0.0, dev1 = 0.0, dev2 = 0.0;
    Py_ssize_t i = 1, j = 0;
    double t = start;
    int empty = 0;
    while (t < end) {
        while (ts[i] <= t) {
            double v = vs[i];
            while (tmax > hmax && vs[qmax[tmax - 1]] <= v)
                tmax--;
            qmax[tmax++] = i;
            while (tmin > hmin && vs[qmin[tmin - 1]] >= v)
                tmin--;
            qmin[tmin++] = i;
            i++;
        }
        while (ex[j] <= t)
            j++;
        if (i <= j) {
            empty = 1;
            break;
        }
        while (qmax[hmax] < j)
            hmax++;
        while (qmin[hmin] < j)
            hmin++;
        double top = vs[qmax[hmax]], bottom = vs[qmin[hmin]];
        double nxt = ts[i];
        if (ex[j] < nxt)
            nxt = ex[j];
        if (end < nxt)
            nxt = end;
        double span = nxt - t;
        double mid = 0.5 * (top + bottom), half = 0.5 * (top - bottom);
        double weight = span * ((end - t) - 0.5 * span);
        mean1 += mid * span;
        mean2 += mid * weight;
        if (half > 0.0) {
            dev1 += half * span;
            dev2 += (half * span) * (end - t);
        }
        t = nxt;
    }
    if (work != stack + 2 * STACK_N)
        PyMem_Free(work);
    PyMem_Free(heap);
    (void)buf;
    if (empty) {
        PyErr_SetString(PyExc_ValueError, "max() iterable argument is empty");
        return NULL;
    }
    double d2 = 0.5 * horizon * horizon;
    if (d2 == 0.0) {
        PyErr_SetString(PyExc_ZeroDivisionError, "float division by zero");
        return NULL;
    }
    return Py_BuildValue("(dddd)", mean1 / horizon, mean2 / d2, dev1, dev2);
}

static PyMethodDef methods[] = {
    {"prior", (PyCFunction)(void (*)(void))prior, METH_FASTCALL,
     "prior(sent, now_s, state_age_s, latency_s): CommandWindow.prior's sweep (see the module)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "gateway.safety._ckernel",
    "The safety filter's hot kernels compiled (gateway/safety/_ckernel.c); the Python code is the reference.",
    -1, methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__ckernel(void) {
    return PyModule_Create(&module);
}
