/* The bicopter's physics step compiled: `sim_vehicle.model.BicopterModel.step_floats` (allocation with
 * saturation, motor/servo lag, the wrench, RK4 on the flight dynamics, ground contact) in C.
 *
 * The pure-Python step in sim_vehicle/model.py is the reference: this file does the same operations in the
 * same order on IEEE doubles with the same libm (sin, cos, atan, sqrt, exp), built without fast-math and
 * without floating-point contraction (no fused multiply-add), so both give bit-equal states
 * (tests/test_sim_model.py compares them). Change one, change the other.
 *
 * Stepper(constants..., omega, tilt): the model's constants (see model.BicopterModel._compiled_stepper) and
 * its rotor speed and tilt lists (updated in place: the actuators' lag state).
 * Stepper.step(s, on_ground, wind, u_z, u_phi, u_theta, u_psi, dt, wn, we, wd)
 *   -> (new state tuple, on_ground, applied u tuple, accel tuple); ValueError on non-finite input or dt <= 0.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

#if defined(__FAST_MATH__)
#error "build without -ffast-math: the compiled step must equal the Python one"
#endif
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("fp-contract=off")
#endif
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#endif

#define N_CONST 28

typedef struct {
    PyObject_HEAD
    double g, kdrag, ixx, ixy, ixz, iyy, iyz, izz;
    double j00, j01, j02, j10, j11, j12, j20, j21, j22;
    double w2_min, w2_max, tilt_max, bm, ab, d, bh, tm, ts;
    double lag_dt, motor_alpha, servo_alpha;
    PyObject *omega;   /* list of 2 floats */
    PyObject *tilt;    /* list of 2 floats */
} Stepper;

static void rates(const Stepper *c, const double *v, double fxm, double fzm, double mx, double my,
                  double mz, double wn, double we, double wd, double *k) {
    /* v: vx, vy, vz, phi, th, psi, p, q, r; k: their 9 derivatives (model.make_rates). */
    double vx = v[0], vy = v[1], vz = v[2], phi = v[3], th = v[4], psi = v[5], p = v[6], q = v[7], r = v[8];
    double cph = cos(phi), sph = sin(phi), cth = cos(th), sth = sin(th), cps = cos(psi), sps = sin(psi);
    double r00 = cth * cps;
    double r10 = cth * sps;
    double r02 = cph * sth * cps + sph * sps;
    double r12 = cph * sth * sps - sph * cps;
    double r22 = cph * cth;
    double ux = vx - wn, uy = vy - we, uz = vz - wd;
    double kd = c->kdrag * sqrt(ux * ux + uy * uy + uz * uz);
    double w, hx, hy, hz, tx, ty, tz;
    k[0] = r00 * fxm + r02 * fzm - kd * ux;
    k[1] = r10 * fxm + r12 * fzm - kd * uy;
    k[2] = c->g - sth * fxm + r22 * fzm - kd * uz;
    w = sph * q + cph * r;
    k[3] = p + w * sth / cth;
    k[4] = cph * q - sph * r;
    k[5] = w / cth;
    hx = c->ixx * p + c->ixy * q + c->ixz * r;
    hy = c->ixy * p + c->iyy * q + c->iyz * r;
    hz = c->ixz * p + c->iyz * q + c->izz * r;
    tx = mx - (q * hz - r * hy);
    ty = my - (r * hx - p * hz);
    tz = mz - (p * hy - q * hx);
    k[6] = c->j00 * tx + c->j01 * ty + c->j02 * tz;
    k[7] = c->j10 * tx + c->j11 * ty + c->j12 * tz;
    k[8] = c->j20 * tx + c->j21 * ty + c->j22 * tz;
}

static void rotor(const Stepper *c, double vertical, double horizontal, double *w2_out, double *tilt_out) {
    /* allocation._rotor */
    double tilt, w2;
    if (vertical <= 0.0) {
        *w2_out = c->w2_min;
        *tilt_out = 0.0;
        return;
    }
    tilt = atan(horizontal / vertical);
    if (tilt > c->tilt_max)
        tilt = c->tilt_max;
    else if (tilt < -c->tilt_max)
        tilt = -c->tilt_max;
    w2 = vertical / cos(tilt);
    if (w2 > c->w2_max)
        w2 = c->w2_max;
    else if (w2 < c->w2_min)
        w2 = c->w2_min;
    *w2_out = w2;
    *tilt_out = tilt;
}

static int get_pair(PyObject *list, double *a, double *b) {
    if (!PyList_CheckExact(list) || PyList_GET_SIZE(list) != 2) {
        PyErr_SetString(PyExc_TypeError, "actuator state: a list of 2 floats");
        return -1;
    }
    *a = PyFloat_AsDouble(PyList_GET_ITEM(list, 0));
    *b = PyFloat_AsDouble(PyList_GET_ITEM(list, 1));
    return PyErr_Occurred() ? -1 : 0;
}

static int set_item(PyObject *list, Py_ssize_t i, double v) {
    PyObject *f = PyFloat_FromDouble(v);
    if (f == NULL)
        return -1;
    PyList_SetItem(list, i, f);   /* steals f, releases the old item */
    return 0;
}

static PyObject *tuple_of(const double *v, Py_ssize_t n) {
    PyObject *t = PyTuple_New(n);
    Py_ssize_t i;
    if (t == NULL)
        return NULL;
    for (i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (f == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, i, f);
    }
    return t;
}

static PyObject *result(const double *s, int on_ground, const double *u, const double *accel) {
    PyObject *st = tuple_of(s, 12), *ut = NULL, *at = NULL, *out;
    if (st == NULL || (ut = tuple_of(u, 4)) == NULL || (at = tuple_of(accel, 3)) == NULL) {
        Py_XDECREF(st);
        Py_XDECREF(ut);
        return NULL;
    }
    out = PyTuple_New(4);
    if (out == NULL) {
        Py_DECREF(st);
        Py_DECREF(ut);
        Py_DECREF(at);
        return NULL;
    }
    PyTuple_SET_ITEM(out, 0, st);
    PyTuple_SET_ITEM(out, 1, PyBool_FromLong(on_ground));
    PyTuple_SET_ITEM(out, 2, ut);
    PyTuple_SET_ITEM(out, 3, at);
    return out;
}

static PyObject *Stepper_step(Stepper *c, PyObject *const *args, Py_ssize_t nargs) {
    double s[12], x[10], in[8], k1[9], k2[9], k3[9], k4[9], n[12], u[4], accel[3];
    double w1, d1, w2, d2, om0, om1, tl0, tl1, fxm, fzm, mx, my, mz, h2, h6, inv_dt, dt, wn, we, wd;
    PyObject *seq, *wind;
    Py_ssize_t i;
    int on_ground;
    if (nargs != 11) {
        PyErr_SetString(PyExc_TypeError,
                        "step(s, on_ground, wind, u_z, u_phi, u_theta, u_psi, dt, wn, we, wd): 11 arguments");
        return NULL;
    }
    seq = PySequence_Fast(args[0], "state: a sequence of 12 floats");
    if (seq == NULL)
        return NULL;
    if (PySequence_Fast_GET_SIZE(seq) != 12) {
        Py_DECREF(seq);
        PyErr_SetString(PyExc_ValueError, "state: 12 floats");
        return NULL;
    }
    for (i = 0; i < 12; i++)
        s[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
    Py_DECREF(seq);
    if (PyErr_Occurred())
        return NULL;
    on_ground = PyObject_IsTrue(args[1]);
    if (on_ground < 0)
        return NULL;
    wind = PySequence_Fast(args[2], "wind_ned: 3 floats");
    if (wind == NULL)
        return NULL;
    if (PySequence_Fast_GET_SIZE(wind) != 3) {
        Py_DECREF(wind);
        PyErr_SetString(PyExc_ValueError, "wind_ned: 3 floats");
        return NULL;
    }
    for (i = 0; i < 3; i++)
        x[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(wind, i));
    Py_DECREF(wind);
    for (i = 0; i < 8; i++)
        in[i] = PyFloat_AsDouble(args[3 + i]);
    if (PyErr_Occurred())
        return NULL;
    dt = in[4];
    wn = in[5] + x[0];
    we = in[6] + x[1];
    wd = in[7] + x[2];
    if (!(isfinite(in[0]) && isfinite(in[1]) && isfinite(in[2]) && isfinite(in[3]) && isfinite(wn)
          && isfinite(we) && isfinite(wd))) {
        PyErr_SetString(PyExc_ValueError, "step: inputs and wind must be finite");
        return NULL;
    }
    if (!(dt > 0.0)) {
        PyErr_SetString(PyExc_ValueError, "step: dt must be > 0");
        return NULL;
    }
    /* allocation.allocate */
    rotor(c, 0.5 * (in[0] + in[1]), 0.5 * (in[2] + in[3]), &w1, &d1);
    rotor(c, 0.5 * (in[0] - in[1]), 0.5 * (in[2] - in[3]), &w2, &d2);
    /* BicopterModel._actuate */
    if (dt != c->lag_dt) {
        c->lag_dt = dt;
        c->motor_alpha = c->tm == 0.0 ? 1.0 : 1.0 - exp(-dt / c->tm);
        c->servo_alpha = c->ts == 0.0 ? 1.0 : 1.0 - exp(-dt / c->ts);
    }
    if (get_pair(c->omega, &om0, &om1) < 0 || get_pair(c->tilt, &tl0, &tl1) < 0)
        return NULL;
    if (c->motor_alpha < 1.0) {
        double am = c->motor_alpha;
        om0 += am * (sqrt(w1) - om0);
        om1 += am * (sqrt(w2) - om1);
        w1 = om0 * om0;
        w2 = om1 * om1;
    } else {
        om0 = sqrt(w1);
        om1 = sqrt(w2);
    }
    if (c->servo_alpha < 1.0) {
        double as = c->servo_alpha;
        tl0 += as * (d1 - tl0);
        tl1 += as * (d2 - tl1);
        d1 = tl0;
        d2 = tl1;
    } else {
        tl0 = d1;
        tl1 = d2;
    }
    if (set_item(c->omega, 0, om0) < 0 || set_item(c->omega, 1, om1) < 0 || set_item(c->tilt, 0, tl0) < 0
        || set_item(c->tilt, 1, tl1) < 0)
        return NULL;
    {   /* allocation.forward_sq */
        double v1 = w1 * cos(d1), v2 = w2 * cos(d2), hh1 = w1 * sin(d1), hh2 = w2 * sin(d2);
        u[0] = v1 + v2;
        u[1] = v1 - v2;
        u[2] = hh1 + hh2;
        u[3] = hh1 - hh2;
    }
    fxm = c->bm * u[2];
    fzm = -c->bm * u[0];
    mx = c->ab * u[1] - c->d * u[3];
    my = -c->bh * u[2];
    mz = c->ab * u[3] + c->d * u[1];
    rates(c, s + 3, fxm, fzm, mx, my, mz, wn, we, wd, k1);
    if (on_ground) {
        if (k1[2] >= 0.0) {
            accel[0] = accel[1] = accel[2] = 0.0;
            return result(s, 1, u, accel);    /* resting: thrust does not exceed the weight */
        }
        on_ground = 0;
    }
    h2 = 0.5 * dt;
    for (i = 0; i < 9; i++)
        x[i] = s[3 + i] + h2 * k1[i];
    rates(c, x, fxm, fzm, mx, my, mz, wn, we, wd, k2);
    for (i = 0; i < 9; i++)
        x[i] = s[3 + i] + h2 * k2[i];
    rates(c, x, fxm, fzm, mx, my, mz, wn, we, wd, k3);
    for (i = 0; i < 9; i++)
        x[i] = s[3 + i] + dt * k3[i];
    rates(c, x, fxm, fzm, mx, my, mz, wn, we, wd, k4);
    h6 = dt / 6.0;
    for (i = 0; i < 3; i++) {
        double v = s[3 + i];
        n[i] = s[i] + h6 * (v + 2.0 * ((v + h2 * k1[i]) + (v + h2 * k2[i])) + (v + dt * k3[i]));
    }
    for (i = 0; i < 9; i++)
        n[3 + i] = s[3 + i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
    if (n[2] >= 0.0) {                        /* touched (or is still on) the ground */
        n[2] = 0.0;
        if (n[5] >= 0.0) {                    /* BicopterModel._rest */
            n[3] = n[4] = n[5] = 0.0;
            n[6] = n[7] = 0.0;
            n[9] = n[10] = n[11] = 0.0;
            on_ground = 1;
        }
    }
    inv_dt = 1.0 / dt;
    accel[0] = (n[3] - s[3]) * inv_dt;
    accel[1] = (n[4] - s[4]) * inv_dt;
    accel[2] = (n[5] - s[5]) * inv_dt;
    return result(n, on_ground, u, accel);
}

static int Stepper_init(Stepper *c, PyObject *args, PyObject *kwds) {
    double *dst[N_CONST - 2] = {&c->g, &c->kdrag, &c->ixx, &c->ixy, &c->ixz, &c->iyy, &c->iyz, &c->izz,
                                &c->j00, &c->j01, &c->j02, &c->j10, &c->j11, &c->j12, &c->j20, &c->j21, &c->j22,
                                &c->w2_min, &c->w2_max, &c->tilt_max, &c->bm, &c->ab, &c->d, &c->bh, &c->tm,
                                &c->ts};
    Py_ssize_t i;
    PyObject *omega, *tilt;
    if (kwds != NULL && PyDict_GET_SIZE(kwds) != 0) {
        PyErr_SetString(PyExc_TypeError, "Stepper: positional arguments only");
        return -1;
    }
    if (PyTuple_GET_SIZE(args) != N_CONST) {
        PyErr_Format(PyExc_TypeError, "Stepper: %d arguments (26 constants, omega, tilt)", N_CONST);
        return -1;
    }
    for (i = 0; i < N_CONST - 2; i++) {
        *dst[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(args, i));
        if (PyErr_Occurred())
            return -1;
    }
    omega = PyTuple_GET_ITEM(args, N_CONST - 2);
    tilt = PyTuple_GET_ITEM(args, N_CONST - 1);
    if (!PyList_CheckExact(omega) || PyList_GET_SIZE(omega) != 2 || !PyList_CheckExact(tilt)
        || PyList_GET_SIZE(tilt) != 2) {
        PyErr_SetString(PyExc_TypeError, "Stepper: omega and tilt are lists of 2 floats");
        return -1;
    }
    c->lag_dt = -1.0;
    c->motor_alpha = c->servo_alpha = 1.0;
    Py_INCREF(omega);
    Py_XSETREF(c->omega, omega);
    Py_INCREF(tilt);
    Py_XSETREF(c->tilt, tilt);
    return 0;
}

static int Stepper_traverse(Stepper *c, visitproc visit, void *arg) {
    Py_VISIT(c->omega);
    Py_VISIT(c->tilt);
    return 0;
}

static int Stepper_clear(Stepper *c) {
    Py_CLEAR(c->omega);
    Py_CLEAR(c->tilt);
    return 0;
}

static void Stepper_dealloc(Stepper *c) {
    PyObject_GC_UnTrack(c);
    Stepper_clear(c);
    Py_TYPE(c)->tp_free((PyObject *)c);
}

static PyMethodDef Stepper_methods[] = {
    {"step", (PyCFunction)(void (*)(void))Stepper_step, METH_FASTCALL,
     "step(s, on_ground, wind, u_z, u_phi, u_theta, u_psi, dt, wn, we, wd) -> (state, on_ground, u, accel)"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject StepperType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "sim_vehicle._cstep.Stepper",
    .tp_doc = "The bicopter's compiled physics step (see sim_vehicle/_cstep.c).",
    .tp_basicsize = sizeof(Stepper),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Stepper_init,
    .tp_dealloc = (destructor)Stepper_dealloc,
    .tp_traverse = (traverseproc)Stepper_traverse,
    .tp_clear = (inquiry)Stepper_clear,
    .tp_methods = Stepper_methods,
};

/* attitude_u(rows, u_z_max, s, roll_ref, pitch_ref, yaw_ref, thrust_norm) -> (u_z, u_phi, u_theta, u_psi):
 * `sim_vehicle.lqr.AttitudeController.control_floats` compiled (the reference, every physics step of the
 * attitude modes): rows is its gain matrix's 3 rows of 6 as 18 floats, s the model's 12-float state tuple.
 * The same operations in the same order: the yaw error wrapped with Python's float modulo (float_rem), each
 * row's dot product summed from 0.0 left to right, then negated (tests/test_sim_lqr.py compares them). */
static double py_rem(double vx, double wx) {
    double mod = fmod(vx, wx);            /* CPython's float_rem, for the finite wx != 0 given here */
    if (mod) {
        if ((wx < 0) != (mod < 0))
            mod += wx;
    } else {
        mod = copysign(0.0, wx);
    }
    return mod;
}

static const double PI = 3.141592653589793, TWO_PI = 2.0 * 3.141592653589793;   /* math.pi, 2.0 * math.pi */

static double wrap_pi(double a) {         /* (a + _PI) % _TWO_PI - _PI, as sim_vehicle.lqr writes it */
    return py_rem(a + PI, TWO_PI) - PI;
}

/* The arguments both laws share: 7 of them, `n_gains` floats in the tuple args[0] into k, the 12-float state
 * tuple args[state_at] into st; -1 with an exception otherwise. */
static int gains_and_state(const char *name, PyObject *const *args, Py_ssize_t nargs, Py_ssize_t n_gains,
                           Py_ssize_t state_at, double *k, double *st) {
    PyObject *rows = args[0], *state;
    Py_ssize_t i;
    if (nargs != 7) {
        PyErr_Format(PyExc_TypeError, "%s takes 7 arguments", name);
        return -1;
    }
    state = args[state_at];
    if (!PyTuple_Check(rows) || PyTuple_GET_SIZE(rows) != n_gains || !PyTuple_Check(state)
            || PyTuple_GET_SIZE(state) != 12) {
        PyErr_Format(PyExc_TypeError, "%s: rows must be %zd floats and the state a 12-tuple", name, n_gains);
        return -1;
    }
    for (i = 0; i < n_gains; i++)
        k[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(rows, i));
    for (i = 0; i < 12; i++)
        st[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(state, i));
    return PyErr_Occurred() ? -1 : 0;
}

static PyObject *attitude_u(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    double k[18], st[12], e0, e1, e2, p, q, r, u[4], u_z_max, thrust, roll_ref, pitch_ref, yaw_ref, phi, th, psi;
    Py_ssize_t i;
    (void)self;
    if (gains_and_state("attitude_u", args, nargs, 18, 2, k, st) < 0)
        return NULL;
    u_z_max = PyFloat_AsDouble(args[1]);
    phi = st[6];
    th = st[7];
    psi = st[8];
    p = st[9];
    q = st[10];
    r = st[11];
    roll_ref = PyFloat_AsDouble(args[3]);
    pitch_ref = PyFloat_AsDouble(args[4]);
    yaw_ref = PyFloat_AsDouble(args[5]);
    thrust = PyFloat_AsDouble(args[6]);
    if (PyErr_Occurred())
        return NULL;
    e0 = phi - roll_ref;
    e1 = th - pitch_ref;
    e2 = wrap_pi(psi - yaw_ref);
    u[0] = thrust * u_z_max;
    for (i = 0; i < 3; i++) {
        const double *a = k + 6 * i;
        u[i + 1] = -(0.0 + a[0] * e0 + a[1] * e1 + a[2] * e2 + a[3] * p + a[4] * q + a[5] * r);
    }
    return tuple_of(u, 4);
}

static int item_double(PyObject *seq, Py_ssize_t i, double *out) {
    PyObject *v = PySequence_GetItem(seq, i);
    if (v == NULL)
        return -1;
    *out = PyFloat_AsDouble(v);
    Py_DECREF(v);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

/* position_u(rows, u_hover, drag_feedforward, s, pos_ref, yaw_ref, vel_ref[, trim]) -> (u_z, u_phi, u_theta,
 * u_psi), or None with a velocity reference and the drag feed-forward on when `trim` (kdrag, gravity, m_over_b:
 * `PositionLQR._trim`'s constants) is not given, or when the trim meets a value it would not take as it is
 * (not finite, a zero thrust, |sin roll| > 1): the Python law then, which raises what it raises:
 * `sim_vehicle.lqr.PositionLQR.control_floats` compiled, as `attitude_u` is (rows: the 4 rows of 12 gains as
 * 48 floats; s: the 12-float state tuple; pos_ref and vel_ref: sequences of 3 numbers). math.cos of an
 * infinite yaw raises ValueError as math.cos does. */
static PyObject *position_u(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    double k[48], st[12], pr[3], vr[3], u_hover, yaw_ref, ex, ey, evx, evy, c, sn, e[12], u[4];
    Py_ssize_t i;
    int feedforward;
    (void)self;
    double u_trim, phi_trim = 0.0, th_trim = 0.0;
    PyObject *trim = NULL;
    if (nargs == 8) {                      /* the trim's constants: the 8th argument */
        trim = args[7];
        if (!PyTuple_Check(trim) || PyTuple_GET_SIZE(trim) != 3) {
            PyErr_SetString(PyExc_TypeError, "position_u: trim must be (kdrag, gravity, m_over_b)");
            return NULL;
        }
        nargs = 7;
    }
    if (gains_and_state("position_u", args, nargs, 48, 3, k, st) < 0)
        return NULL;
    u_hover = PyFloat_AsDouble(args[1]);
    feedforward = PyObject_IsTrue(args[2]);
    if (feedforward < 0 || PyErr_Occurred())
        return NULL;
    for (i = 0; i < 3; i++) {              /* the Python law's order: vel_ref, then pos_ref x, y; z later */
        if (item_double(args[6], i, &vr[i]) < 0)
            return NULL;
    }
    if (item_double(args[4], 0, &pr[0]) < 0 || item_double(args[4], 1, &pr[1]) < 0)
        return NULL;
    ex = st[0] - pr[0];
    ey = st[1] - pr[1];
    evx = st[3] - vr[0];
    evy = st[4] - vr[1];
    if (isinf(st[8])) {
        PyErr_SetString(PyExc_ValueError, "math domain error");
        return NULL;
    }
    c = cos(st[8]);
    sn = sin(st[8]);
    u_trim = u_hover;
    if (feedforward && (vr[0] != 0.0 || vr[1] != 0.0 || vr[2] != 0.0)) {
        /* `PositionLQR._trim(c * rvx + s * rvy, -s * rvx + c * rvy, rvz)`, its operations in its order */
        double kdrag, g, m_over_b, hx, hy, hz, kv, ax, ay, az, norm, sin_roll;
        if (trim == NULL)
            Py_RETURN_NONE;                /* the drag trim: the Python law */
        kdrag = PyFloat_AsDouble(PyTuple_GET_ITEM(trim, 0));
        g = PyFloat_AsDouble(PyTuple_GET_ITEM(trim, 1));
        m_over_b = PyFloat_AsDouble(PyTuple_GET_ITEM(trim, 2));
        if (PyErr_Occurred())
            return NULL;
        hx = c * vr[0] + sn * vr[1];
        hy = -sn * vr[0] + c * vr[1];
        hz = vr[2];
        kv = kdrag * sqrt(hx * hx + hy * hy + hz * hz);
        ax = kv * hx;
        ay = kv * hy;
        az = kv * hz - g;
        norm = sqrt(ax * ax + ay * ay + az * az);
        if (!isfinite(norm) || norm == 0.0 || !isfinite(ax) || !isfinite(ay) || !isfinite(az))
            Py_RETURN_NONE;                /* nan, inf or a division by zero: the Python law */
        sin_roll = ay / norm;
        if (!(fabs(sin_roll) <= 1.0) || (ax == 0.0 && az == 0.0))
            Py_RETURN_NONE;                /* asin's domain; atan2's signed zeros: the Python law */
        u_trim = norm * m_over_b;
        phi_trim = asin(sin_roll);
        th_trim = atan2(-ax, -az);
    }
    if (item_double(args[4], 2, &pr[2]) < 0)
        return NULL;
    yaw_ref = PyFloat_AsDouble(args[5]);
    if (yaw_ref == -1.0 && PyErr_Occurred())
        return NULL;
    e[0] = c * ex + sn * ey;
    e[1] = -sn * ex + c * ey;
    e[2] = st[2] - pr[2];
    e[3] = c * evx + sn * evy;
    e[4] = -sn * evx + c * evy;
    e[5] = st[5] - vr[2];
    e[6] = st[6] - phi_trim;
    e[7] = st[7] - th_trim;
    e[8] = wrap_pi(st[8] - yaw_ref);
    e[9] = st[9];
    e[10] = st[10];
    e[11] = st[11];
    for (i = 0; i < 4; i++) {
        const double *a = k + 12 * i;
        double acc = 0.0 + a[0] * e[0];
        Py_ssize_t j;
        for (j = 1; j < 12; j++)
            acc = acc + a[j] * e[j];
        u[i] = i == 0 ? u_trim - acc : -acc;
    }
    return tuple_of(u, 4);
}

/* gauss_markov(rng, value, keep, kick, limit) -> keep * value + kick * rng.gauss(0.0, 1.0), clipped to
 * +-limit: `sim_vehicle.world._GaussMarkov.advance`'s step compiled, CPython's random.Random.gauss written
 * out (its cached second draw `gauss_next` read and written on `rng`; rng.random() called as it calls it;
 * the same libm log, sqrt, cos, sin), so the draws, their order and the value are bit-equal
 * (tests/test_sim_world.py compares them). */
static PyObject *gauss_markov(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    static PyObject *s_gauss_next = NULL, *s_random = NULL;
    PyObject *rng, *zo, *r;
    double value, keep, kick, limit, z, x, x2pi, g2rad, u;
    (void)self;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "gauss_markov takes 5 arguments");
        return NULL;
    }
    if (s_gauss_next == NULL && (s_gauss_next = PyUnicode_InternFromString("gauss_next")) == NULL)
        return NULL;
    if (s_random == NULL && (s_random = PyUnicode_InternFromString("random")) == NULL)
        return NULL;
    rng = args[0];
    value = PyFloat_AsDouble(args[1]);
    keep = PyFloat_AsDouble(args[2]);
    kick = PyFloat_AsDouble(args[3]);
    limit = PyFloat_AsDouble(args[4]);
    if (PyErr_Occurred())
        return NULL;
    zo = PyObject_GetAttr(rng, s_gauss_next);             /* z = self.gauss_next */
    if (zo == NULL)
        return NULL;
    if (PyObject_SetAttr(rng, s_gauss_next, Py_None) < 0) {   /* self.gauss_next = None */
        Py_DECREF(zo);
        return NULL;
    }
    if (zo == Py_None) {
        Py_DECREF(zo);
        r = PyObject_CallMethodNoArgs(rng, s_random);     /* x2pi = random() * TWOPI */
        if (r == NULL)
            return NULL;
        u = PyFloat_AsDouble(r);
        Py_DECREF(r);
        if (u == -1.0 && PyErr_Occurred())
            return NULL;
        x2pi = u * (2.0 * 3.141592653589793);
        r = PyObject_CallMethodNoArgs(rng, s_random);     /* g2rad = sqrt(-2.0 * log(1.0 - random())) */
        if (r == NULL)
            return NULL;
        u = PyFloat_AsDouble(r);
        Py_DECREF(r);
        if (u == -1.0 && PyErr_Occurred())
            return NULL;
        g2rad = sqrt(-2.0 * log(1.0 - u));
        z = cos(x2pi) * g2rad;
        r = PyFloat_FromDouble(sin(x2pi) * g2rad);        /* self.gauss_next = sin(x2pi) * g2rad */
        if (r == NULL || PyObject_SetAttr(rng, s_gauss_next, r) < 0) {
            Py_XDECREF(r);
            return NULL;
        }
        Py_DECREF(r);
    } else {
        z = PyFloat_AsDouble(zo);
        Py_DECREF(zo);
        if (z == -1.0 && PyErr_Occurred())
            return NULL;
    }
    x = keep * value + kick * (0.0 + z * 1.0);             /* mu + z * sigma, mu 0.0, sigma 1.0 */
    return PyFloat_FromDouble(x > limit ? limit : (x < -limit ? -limit : x));
}

static PyMethodDef cstep_functions[] = {
    {"gauss_markov", (PyCFunction)(void (*)(void))gauss_markov, METH_FASTCALL,
     "gauss_markov(rng, value, keep, kick, limit) -> the Gauss-Markov step's clipped value"},
    {"position_u", (PyCFunction)(void (*)(void))position_u, METH_FASTCALL,
     "position_u(rows, u_hover, drag_feedforward, s, pos_ref, yaw_ref, vel_ref[, trim]) -> (u_z, u_phi, u_theta, u_psi) or None"},
    {"attitude_u", (PyCFunction)(void (*)(void))attitude_u, METH_FASTCALL,
     "attitude_u(rows, u_z_max, s, roll_ref, pitch_ref, yaw_ref, thrust_norm) -> (u_z, u_phi, u_theta, u_psi)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef cstep_module = {
    PyModuleDef_HEAD_INIT, "sim_vehicle._cstep",
    "The bicopter's physics step compiled (the pure-Python step in sim_vehicle.model is the reference).", -1,
    cstep_functions,
};

PyMODINIT_FUNC PyInit__cstep(void) {
    PyObject *m;
    if (PyType_Ready(&StepperType) < 0)
        return NULL;
    m = PyModule_Create(&cstep_module);
    if (m == NULL)
        return NULL;
    Py_INCREF(&StepperType);
    if (PyModule_AddObject(m, "Stepper", (PyObject *)&StepperType) < 0) {
        Py_DECREF(&StepperType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
