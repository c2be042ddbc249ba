/* The safety filter's hot kernels compiled: `gateway.safety.prediction.CommandWindow.prior`'s sweep and
 * `gateway.safety.altitude_filter.AltitudeFilter.filter`'s ceiling-only closed form, in C.
 *
 * The pure-Python code (gateway/safety/prediction.py, gateway/safety/altitude_filter.py) is the reference:
 * this file does the same operations in the same order on IEEE doubles, built without fast-math and without
 * floating-point contraction (no fused multiply-add), so both give the same bits (tests/test_safety_compiled.py
 * compares them on random inputs, NaN, inf and extremes included). Change one, change the other.
 *
 * prior(sent, now_s, state_age_s, latency_s) -> None (no command), a 4-tuple of floats (velocity_level,
 *   position_level, deviation_s, deviation_s2), or NotImplemented when an input is not what the sweep
 *   handles (an argument or entry not an exact float, an entry not an exact 2-tuple): the caller then runs
 *   the Python code. `sent` is the window's deque of (t_s, value) tuples, oldest first. Raises what the
 *   Python code raises: ZeroDivisionError when a level's divisor is 0.0, ValueError when no command is a
 *   candidate at some instant (only with a negative latency).
 *
 * ThrustKernel(...).filter(state, nominal, state_age_s, prior) -> a FilterResult, or NotImplemented whenever
 *   the Python code would raise or take another path (non-finite input, a bad age or prior, an input that is
 *   not an exact float / exact VerticalState / exact PriorCommand, the floor row active): the caller then
 *   runs the Python code, which raises or answers. It never raises for an input (only TypeError on a wrong
 *   number of arguments and MemoryError).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <structmember.h>
#include <time.h>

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


/* ---------------------------------------------------------------------------------------------------------
 * AltitudeFilter.filter for normalised thrust when the ceiling is the only row and the closed form solves it:
 * `_check_finite` -> `barriers.thrust_model` -> `_judged_states` (with `_widen`) -> `_filter_ceiling`
 * (altitude_filter.py), on doubles. The constants are the filter's (`AltitudeFilter._kernel_args`).
 */

#define N_STATE_FIELDS 7
static const char *const STATE_FIELDS[N_STATE_FIELDS] = {
    "z_m", "vz_mps", "roll_rad", "pitch_rad", "airborne", "landing", "accel_extra_mps2"};
enum { F_Z, F_VZ, F_ROLL, F_PITCH, F_AIRBORNE, F_LANDING, F_EXTRA };
#define A_EPS 1e-9
#define ACTIVE_EPS 1e-9

typedef struct {
    PyObject_HEAD
    PyObject *state_type, *prior_type, *result_type, *solver, *clock;
    Py_ssize_t offsets[N_STATE_FIELDS];     /* where VerticalState's slots are */
    double g, hover, z_ceiling, margin, margin_sq, brake_k, p1, p2, delta, u_min, u_max;
    double command_latency, height_error, vz_error;
    int quadratic, braking, widen, predict, floor, accel;
} ThrustKernel;

static void tk_dealloc(ThrustKernel *k) {
    Py_XDECREF(k->state_type);
    Py_XDECREF(k->prior_type);
    Py_XDECREF(k->result_type);
    Py_XDECREF(k->solver);
    Py_XDECREF(k->clock);
    Py_TYPE(k)->tp_free((PyObject *)k);
}

static int as_double(PyObject *o, double *out) {
    if (!PyFloat_CheckExact(o)) {
        PyErr_Format(PyExc_TypeError, "ThrustKernel: expected a float, not %R", o);
        return -1;
    }
    *out = PyFloat_AS_DOUBLE(o);
    return 0;
}

/* ThrustKernel(state_type, prior_type, result_type, solver, clock, g, hover, z_ceiling, margin, margin_sq,
 *              brake_k or None, p1, p2, delta, u_min, u_max, command_latency, height_error, vz_error,
 *              quadratic, widen, predict, floor, accel)
 * accel False: `filter` (normalised thrust, limits the thrust limits); True: `filter_acceleration` (a commanded
 * NED acceleration, g_u = 1, limits the acceleration limits; `_decide` on the ceiling row alone, which gives
 * `_filter_ceiling`'s bits: tests/test_safety_compiled.py holds both to the Python code). */
static PyObject *tk_new(PyTypeObject *type, PyObject *args, PyObject *kw) {
    if (kw != NULL && PyDict_GET_SIZE(kw) != 0) {
        PyErr_SetString(PyExc_TypeError, "ThrustKernel takes no keyword arguments");
        return NULL;
    }
    if (!PyTuple_Check(args) || PyTuple_GET_SIZE(args) != 24) {
        PyErr_SetString(PyExc_TypeError, "ThrustKernel takes 24 arguments (see AltitudeFilter._kernel_args)");
        return NULL;
    }
    PyObject *st = PyTuple_GET_ITEM(args, 0), *pt = PyTuple_GET_ITEM(args, 1), *rt = PyTuple_GET_ITEM(args, 2);
    if (!PyType_Check(st) || !PyType_Check(pt) || !PyType_Check(rt)
            || !PyType_IsSubtype((PyTypeObject *)pt, &PyTuple_Type)
            || !PyType_IsSubtype((PyTypeObject *)rt, &PyTuple_Type)) {
        PyErr_SetString(PyExc_TypeError, "ThrustKernel: state, prior and result types expected");
        return NULL;
    }
    ThrustKernel *k = (ThrustKernel *)type->tp_alloc(type, 0);
    if (k == NULL)
        return NULL;
    for (int f = 0; f < N_STATE_FIELDS; f++) {     /* the slots of the state's (frozen, slotted) dataclass */
        PyObject *d = PyObject_GetAttrString(st, STATE_FIELDS[f]);
        if (d == NULL) {
            Py_DECREF(k);
            return NULL;
        }
        int ok = Py_IS_TYPE(d, &PyMemberDescr_Type)
                 && ((PyMemberDescrObject *)d)->d_member->type == T_OBJECT_EX;
        if (ok)
            k->offsets[f] = ((PyMemberDescrObject *)d)->d_member->offset;
        Py_DECREF(d);
        if (!ok) {
            PyErr_Format(PyExc_TypeError, "ThrustKernel: %s is not a slot of the state type", STATE_FIELDS[f]);
            Py_DECREF(k);
            return NULL;
        }
    }
    Py_INCREF(st);
    k->state_type = st;
    Py_INCREF(pt);
    k->prior_type = pt;
    Py_INCREF(rt);
    k->result_type = rt;
    k->solver = PyTuple_GET_ITEM(args, 3);
    Py_INCREF(k->solver);
    k->clock = PyTuple_GET_ITEM(args, 4);
    Py_INCREF(k->clock);
    double *dst[] = {&k->g, &k->hover, &k->z_ceiling, &k->margin, &k->margin_sq};
    for (int i = 0; i < 5; i++)
        if (as_double(PyTuple_GET_ITEM(args, 5 + i), dst[i]) < 0) {
            Py_DECREF(k);
            return NULL;
        }
    PyObject *bk = PyTuple_GET_ITEM(args, 10);
    k->braking = bk != Py_None;
    k->brake_k = 0.0;
    if (k->braking && as_double(bk, &k->brake_k) < 0) {
        Py_DECREF(k);
        return NULL;
    }
    double *dst2[] = {&k->p1, &k->p2, &k->delta, &k->u_min, &k->u_max, &k->command_latency, &k->height_error,
                      &k->vz_error};
    for (int i = 0; i < 8; i++)
        if (as_double(PyTuple_GET_ITEM(args, 11 + i), dst2[i]) < 0) {
            Py_DECREF(k);
            return NULL;
        }
    int *flags[] = {&k->quadratic, &k->widen, &k->predict, &k->floor, &k->accel};
    for (int i = 0; i < 5; i++) {
        PyObject *b = PyTuple_GET_ITEM(args, 19 + i);
        if (!PyBool_Check(b)) {
            PyErr_SetString(PyExc_TypeError, "ThrustKernel: flags must be bools");
            Py_DECREF(k);
            return NULL;
        }
        *flags[i] = b == Py_True;
    }
    return (PyObject *)k;
}

/* `time.perf_counter()` in seconds (only differences are used: FilterResult.solve_time_s) */
static int perf_s(ThrustKernel *k, double *out) {
#if defined(CLOCK_MONOTONIC) && !defined(_WIN32)
    (void)k;
    struct timespec ts;
    if (clock_gettime(CLOCK_MONOTONIC, &ts) == 0) {
        *out = (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
        return 0;
    }
#endif
    PyObject *r = PyObject_CallNoArgs(k->clock);
    if (r == NULL)
        return -1;
    *out = PyFloat_AsDouble(r);
    Py_DECREF(r);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

#define SLOT(obj, f) (*(PyObject **)((char *)(obj) + k->offsets[f]))
#define FLOAT_SLOT(var, f)                                          \
    do {                                                            \
        PyObject *o_ = SLOT(state, f);                              \
        if (o_ == NULL || !PyFloat_CheckExact(o_))                  \
            Py_RETURN_NOTIMPLEMENTED;                               \
        var = PyFloat_AS_DOUBLE(o_);                                \
    } while (0)

/* hocbf.braking_speed_limit */
static void braking_speed_limit(double x, double p1, double kk, double *speed, double *slope) {
    double s = 1.0 + kk * fabs(x);
    double root = sqrt(s);
    *speed = p1 * x / root;
    *slope = p1 * (1.0 + 0.5 * kk * fabs(x)) / (s * root);
}

static PyObject *tk_filter(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    ThrustKernel *k = (ThrustKernel *)self;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "filter(state, nominal, state_age_s, prior)");
        return NULL;
    }
    PyObject *state = args[0], *nominal = args[1], *age_o = args[2], *prior = args[3];
    if ((PyObject *)Py_TYPE(state) != k->state_type || !PyFloat_CheckExact(nominal))
        Py_RETURN_NOTIMPLEMENTED;
    if (k->floor) {       /* `filter`: the floor row counts airborne and not landing: the general path */
        PyObject *air = SLOT(state, F_AIRBORNE), *landing = SLOT(state, F_LANDING);
        if (air == NULL || landing == NULL || !PyBool_Check(air) || !PyBool_Check(landing))
            Py_RETURN_NOTIMPLEMENTED;
        if (air == Py_True && landing == Py_False)
            Py_RETURN_NOTIMPLEMENTED;
    }
    double z, vz, roll, pitch, extra;
    FLOAT_SLOT(z, F_Z);
    FLOAT_SLOT(vz, F_VZ);
    FLOAT_SLOT(roll, F_ROLL);
    FLOAT_SLOT(pitch, F_PITCH);
    FLOAT_SLOT(extra, F_EXTRA);
    double nom = PyFloat_AS_DOUBLE(nominal);
    double g = k->g;
    /* `_check_finite` (filter with `_widen`, filter_acceleration), or `_filter_ceiling`'s check: the same sum */
    if (!isfinite(z + vz + roll + pitch + extra + nom))
        Py_RETURN_NOTIMPLEMENTED;
    double mf, mg;
    if (k->accel) {                                /* barriers.acceleration_model */
        mf = extra;
        mg = 1.0;
    } else {                                       /* barriers.thrust_model */
        mf = g + extra;
        mg = -g * cos(roll) * cos(pitch) / k->hover;
    }
    if (k->widen) {
        /* _judged_states */
        if (!PyFloat_CheckExact(age_o))
            Py_RETURN_NOTIMPLEMENTED;
        double age = PyFloat_AS_DOUBLE(age_o);
        if (!(isfinite(age) && age >= 0.0))
            Py_RETURN_NOTIMPLEMENTED;
        double h = k->predict ? age + k->command_latency : 0.0;
        double vl, pl, d1, d2;
        if (prior == Py_None) {                    /* PriorCommand.unknown(u_min, u_max, horizon) */
            double mid = 0.5 * (k->u_min + k->u_max), half = 0.5 * (k->u_max - k->u_min);
            vl = pl = mid;
            d1 = half * h;
            d2 = 0.5 * half * h * h;
        } else {
            if ((PyObject *)Py_TYPE(prior) != k->prior_type || PyTuple_GET_SIZE(prior) != 4)
                Py_RETURN_NOTIMPLEMENTED;
            double p[4];
            for (int i = 0; i < 4; i++) {
                PyObject *o = PyTuple_GET_ITEM(prior, i);
                if (!PyFloat_CheckExact(o))
                    Py_RETURN_NOTIMPLEMENTED;
                p[i] = PyFloat_AS_DOUBLE(o);
                if (!isfinite(p[i]))
                    Py_RETURN_NOTIMPLEMENTED;
            }
            if (p[2] < 0.0 || p[3] < 0.0)
                Py_RETURN_NOTIMPLEMENTED;
            vl = p[0];
            pl = p[1];
            d1 = p[2];
            d2 = p[3];
        }
        if (!k->predict)                           /* PriorCommand.steady(0.0) */
            vl = pl = d1 = d2 = 0.0;
        double gain = fabs(mg), delta = k->delta;
        double z_err0 = k->height_error, vz_err0 = k->vz_error;
        double a1 = mf + mg * vl;
        double a2 = mf + mg * pl;
        /* the inline predictions; where `predict` would raise, Python says so */
        if (!(isfinite(z) && isfinite(vz) && isfinite(a1) && isfinite(h) && isfinite(delta) && isfinite(z_err0)
              && isfinite(vz_err0) && isfinite(a2) && h >= 0.0 && delta >= 0.0 && z_err0 >= 0.0 && vz_err0 >= 0.0))
            Py_RETURN_NOTIMPLEMENTED;
        double z_m = z + vz * h + 0.5 * a2 * h * h;
        double vz_p = vz + a1 * h;
        double z_error = (z_err0 + vz_err0 * h + 0.5 * delta * h * h) + gain * d2;
        double vz_error = (vz_err0 + delta * h) + gain * d1;
        z = z_m - z_error;                         /* toward the ceiling */
        vz = vz_p - vz_error;
    }
    /* _filter_ceiling (thrust), _decide on the ceiling row (acceleration) */
    double start;
    if (perf_s(k, &start) < 0)
        return NULL;
    if (k->accel ? !(isfinite(z) && isfinite(vz)) : !isfinite(z + vz + roll + pitch + extra + nom))
        Py_RETURN_NOTIMPLEMENTED;             /* _filter_ceiling raises; _decide: Python says what it does */
    double drift = mf;                         /* the model again: the same values as _filter_ceiling's */
    double gain = mg;
    double e = z - k->z_ceiling;
    double dg, hh, lf_h, lf2_h, lglf_h;
    if (k->quadratic) {
        double abs_e = fabs(e);
        dg = 2.0 * abs_e;
        hh = e * abs_e - k->margin_sq;
        lf_h = dg * vz;
        lf2_h = 2.0 * (e > 0.0 ? 1.0 : (e < 0.0 ? -1.0 : 0.0)) * vz * vz + dg * drift;
        lglf_h = dg * gain;
    } else {
        dg = 1.0;
        hh = e - k->margin;
        lf_h = vz;
        lf2_h = drift;
        lglf_h = gain;
    }
    double p1 = k->p1, alpha1, alpha1_prime;
    if (!k->braking) {
        alpha1 = p1 * hh;
        alpha1_prime = p1;
    } else if (!k->quadratic) {
        braking_speed_limit(hh, p1, k->brake_k, &alpha1, &alpha1_prime);
    } else if (e <= 0.0) {
        alpha1 = p1 * hh;
        alpha1_prime = p1;
    } else {
        double speed, slope;
        braking_speed_limit(e - k->margin, p1, k->brake_k, &speed, &slope);
        alpha1 = 2.0 * e * speed;
        alpha1_prime = speed / e + slope;
    }
    double b = (lf2_h + (alpha1_prime + k->p2) * lf_h + k->p2 * alpha1 - dg * k->delta);
    double u_min = k->u_min, u_max = k->u_max;
    /* _bounds(-lglf_h, b, e, gain, u_min, u_max, widen and h < 0 and lf_h < 0) */
    double a = -lglf_h;
    if (!(isfinite(a) && isfinite(b)))
        Py_RETURN_NOTIMPLEMENTED;
    int recover = k->widen && hh < 0.0 && lf_h < 0.0;
    double raw_lower = -INFINITY, raw_upper = INFINITY;
    if (a > A_EPS)
        raw_upper = b / a;
    else if (a < -A_EPS)
        raw_lower = b / a;
    double lower, upper;
    int forced;
    if (e > 0.0 && !recover && (a > A_EPS || a < -A_EPS)) {
        lower = raw_lower, upper = raw_upper, forced = 0;
    } else if (e > 0.0 && !recover && b >= 0.0) {
        lower = -INFINITY, upper = INFINITY, forced = 0;
    } else if (gain > A_EPS) {
        lower = u_max, upper = INFINITY, forced = 1;
    } else if (gain < -A_EPS) {
        lower = -INFINITY, upper = u_min, forced = 1;
    } else {
        lower = -INFINITY, upper = INFINITY, forced = 1;
    }
    /* solve_closed_form for one row */
    double u_nom = nom < u_min ? u_min : (nom > u_max ? u_max : nom);
    double lo = lower > u_min ? lower : u_min;
    double hi = upper < u_max ? upper : u_max;
    double value;
    int infeasible;
    if (lo <= hi) {
        value = u_nom < lo ? lo : (u_nom > hi ? hi : u_nom);
        infeasible = forced;
    } else {
        value = upper < u_min ? u_min : u_max;
        infeasible = 1;
    }
    double slack = value > raw_upper ? value - raw_upper : (value < raw_lower ? raw_lower - value : 0.0);
    int active = fabs(value - nom) > ACTIVE_EPS;
    double stop;
    if (perf_s(k, &stop) < 0)
        return NULL;
    PyTypeObject *rt = (PyTypeObject *)k->result_type;
    PyObject *r = rt->tp_alloc(rt, 9);
    if (r == NULL)
        return NULL;
    PyObject *items[9];
    items[0] = PyFloat_FromDouble(value);
    Py_INCREF(nominal);
    items[1] = nominal;
    items[2] = active ? Py_True : Py_False;
    Py_INCREF(items[2]);
    items[3] = infeasible ? Py_True : Py_False;
    Py_INCREF(items[3]);
    items[4] = PyFloat_FromDouble(hh);
    Py_INCREF(Py_None);
    items[5] = Py_None;
    items[6] = PyFloat_FromDouble(slack);
    items[7] = PyFloat_FromDouble(stop - start);
    Py_INCREF(k->solver);
    items[8] = k->solver;
    int failed = 0;
    for (int i = 0; i < 9; i++) {
        if (items[i] == NULL)
            failed = 1;
        PyTuple_SET_ITEM(r, i, items[i]);     /* NULL stays NULL: the tuple's dealloc skips it */
    }
    if (failed) {
        Py_DECREF(r);
        return NULL;
    }
    return r;
}

static PyMethodDef tk_methods[] = {
    {"filter", (PyCFunction)(void (*)(void))tk_filter, METH_FASTCALL,
     "filter(state, nominal, state_age_s, prior): AltitudeFilter.filter's ceiling-only closed form, or "
     "NotImplemented (see the module)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject ThrustKernelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "gateway.safety._ckernel.ThrustKernel",
    .tp_basicsize = sizeof(ThrustKernel),
    .tp_dealloc = (destructor)tk_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "AltitudeFilter.filter's ceiling-only closed form on the filter's constants (see the module).",
    .tp_methods = tk_methods,
    .tp_new = tk_new,
};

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
    if (PyType_Ready(&ThrustKernelType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    Py_INCREF(&ThrustKernelType);
    if (PyModule_AddObject(m, "ThrustKernel", (PyObject *)&ThrustKernelType) < 0) {
        Py_DECREF(&ThrustKernelType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
