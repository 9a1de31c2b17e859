/*
 * A softtrack backend plugin in C (ABI 2): each joint, however many the experiment declares,
 * is the linear model the host hands over,
 * G(s) = gamma0 / (s^2 + gamma1 s + gamma2) from PWM percent to angle, integrated with
 * classical Runge-Kutta over 20 sub-steps per loop period, and measured without noise.
 * It is the built-in plant's "linear" preset computed another way.
 *
 *   cc -shared -fPIC -O2 -I../../plugin/include linear_plant.c -o liblinear_plant.so
 *
 * backend.config: `substeps = N` (default 20) is the one key it reads.
 * Build with -DLINEAR_PLANT_FLAGS=ST_FLAG_SERIAL (or ST_FLAG_REAL_TIME) to see how the host
 * runs a plugin that asks for one trial at a time (or one instance for the whole run).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "softtrack_plugin.h"

#ifndef LINEAR_PLANT_FLAGS
#define LINEAR_PLANT_FLAGS 0
#endif

struct st_instance {
    uint32_t n;      /* the joint count create was given */
    st_joint_model *joints;
    double (*x)[2];  /* per joint: angle, velocity */
    double *pwm;
    double period_s;
    int substeps;
    long step;
    char error[256];
};

static void fail(char *buf, size_t len, const char *message) {
    if (buf != NULL && len > 0) {
        snprintf(buf, len, "%s", message);
    }
}

static void destroy(st_instance *self) {
    if (self != NULL) {
        free(self->joints);
        free(self->x);
        free(self->pwm);
        free(self);
    }
}

static st_status create(const st_create_args *args, st_instance **out, char *error, size_t error_len) {
    if (args->struct_size < sizeof(st_create_args)) {
        fail(error, error_len, "create arguments are too short");
        return ST_ERROR;
    }
    int substeps = 20;
    /* The config is TOML text; this plugin reads one integer key and ignores the rest. */
    char config[256] = {0};
    size_t len = args->config_len < sizeof config - 1 ? args->config_len : sizeof config - 1;
    memcpy(config, args->config, len);
    const char *key = strstr(config, "substeps");
    if (key != NULL && sscanf(key, "substeps = %d", &substeps) != 1) {
        fail(error, error_len, "backend.config.substeps: expected an integer");
        return ST_ERROR;
    }
    if (substeps < 1 || substeps > 10000) {
        fail(error, error_len, "backend.config.substeps: expected 1 to 10000");
        return ST_ERROR;
    }
    /* The host's arrays live only during this call: keep copies of what is used later. */
    uint32_t n = args->joint_count;
    st_instance *self = calloc(1, sizeof *self);
    if (self != NULL) {
        self->joints = calloc(n, sizeof *self->joints);
        self->x = calloc(n, sizeof *self->x);
        self->pwm = calloc(n, sizeof *self->pwm);
    }
    if (self == NULL || self->joints == NULL || self->x == NULL || self->pwm == NULL) {
        destroy(self);
        fail(error, error_len, "out of memory");
        return ST_ERROR;
    }
    self->n = n;
    for (uint32_t j = 0; j < n; j++) {
        self->joints[j] = args->joints[j].model;
    }
    self->period_s = args->period_s;
    self->substeps = substeps;
    *out = self;
    return ST_OK;
}

static st_status reset(st_instance *self, const double *initial_rad, uint64_t seed) {
    (void)seed; /* no noise, nothing to seed */
    for (uint32_t j = 0; j < self->n; j++) {
        self->x[j][0] = initial_rad[j];
        self->x[j][1] = 0.0;
        self->pwm[j] = 0.0;
    }
    self->step = 0;
    return ST_OK;
}

static st_status read(st_instance *self, st_sample *out) {
    out->time_s = (double)self->step * self->period_s;
    out->missed = 0;
    for (uint32_t j = 0; j < self->n; j++) {
        memset(&out->joints[j], 0, sizeof out->joints[j]);
        out->joints[j].angle = self->x[j][0];
        out->joints[j].true_angle = self->x[j][0];
        out->joints[j].true_velocity = self->x[j][1];
        out->joints[j].flags = ST_HAS_TRUE_ANGLE | ST_HAS_TRUE_VELOCITY;
    }
    return ST_OK;
}

/* x'' = gamma0 u - gamma1 x' - gamma2 x */
static void derivative(const st_joint_model *m, double u, const double x[2], double dx[2]) {
    dx[0] = x[1];
    dx[1] = m->gamma0 * u - m->gamma1 * x[1] - m->gamma2 * x[0];
}

static st_status write(st_instance *self, const double *pwm_percent) {
    double h = self->period_s / self->substeps;
    for (uint32_t j = 0; j < self->n; j++) {
        if (!(pwm_percent[j] == pwm_percent[j]) || pwm_percent[j] > 1e6 || pwm_percent[j] < -1e6) {
            snprintf(self->error, sizeof self->error, "PWM %g on joint %u is not a number it can use", pwm_percent[j], j);
            return ST_ACTUATOR;
        }
        self->pwm[j] = pwm_percent[j];
        const st_joint_model *m = &self->joints[j];
        double *x = self->x[j];
        for (int k = 0; k < self->substeps; k++) {
            double k1[2], k2[2], k3[2], k4[2], t[2];
            derivative(m, self->pwm[j], x, k1);
            t[0] = x[0] + 0.5 * h * k1[0]; t[1] = x[1] + 0.5 * h * k1[1];
            derivative(m, self->pwm[j], t, k2);
            t[0] = x[0] + 0.5 * h * k2[0]; t[1] = x[1] + 0.5 * h * k2[1];
            derivative(m, self->pwm[j], t, k3);
            t[0] = x[0] + h * k3[0]; t[1] = x[1] + h * k3[1];
            derivative(m, self->pwm[j], t, k4);
            x[0] += h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]);
            x[1] += h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]);
        }
    }
    self->step++;
    return ST_OK;
}

static st_status safe_stop(st_instance *self) {
    for (uint32_t j = 0; j < self->n; j++) {
        self->pwm[j] = 0.0;
    }
    return ST_OK;
}

static size_t last_error(const st_instance *self, char *buf, size_t len) {
    fail(buf, len, self->error);
    return strlen(self->error);
}


static const st_vtable VTABLE = {
    .abi_version = SOFTTRACK_ABI_VERSION,
    .struct_size = sizeof(st_vtable),
    .flags = LINEAR_PLANT_FLAGS,
    .create = create,
    .reset = reset,
    .read = read,
    .write = write,
    .safe_stop = safe_stop,
    .last_error = last_error,
    .destroy = destroy,
};

const st_vtable *softtrack_backend_v2(void) {
    return &VTABLE;
}
