/*
 * softtrack plugin ABI, version 1: a backend in a shared library. FROZEN: this is the header
 * plugins of ABI 1 were built against, kept so they can still be built and tested. softtrack
 * still loads them, for an experiment whose joints are the shoulder's two, abad then fe, and
 * refuses them for any other joint set. New plugins use softtrack_plugin.h (ABI 2).
 *
 * A plugin exports one function, softtrack_backend_v1, that returns a pointer to a static
 * st_vtable. The host checks abi_version and struct_size before it calls anything.
 *
 * Rules:
 * - Memory: the host owns every buffer it passes in (config bytes, error buffers, samples);
 *   the plugin owns its instances and frees them in destroy. Nothing allocated on one side is
 *   freed on the other.
 * - Errors: every call but last_error and destroy returns an st_status. On failure the
 *   instance keeps a message that last_error copies out; create writes its message straight
 *   into the buffer it is given. A plugin must never let an exception, a Rust panic or a
 *   longjmp cross the boundary: catch it and return ST_PANIC. A crash (a bad pointer, abort)
 *   ends the host process with it: the host can only check what a plugin returns.
 * - Threads: the host calls an instance from one thread at a time, but not always the same
 *   thread. Without ST_FLAG_SERIAL it may use different instances on different threads at
 *   once (one per trial), so instances must not share mutable state.
 * - Real time: with ST_FLAG_REAL_TIME the plugin is paced by hardware; the host then creates
 *   one instance for the whole run and runs its trials one after the other.
 * - Checking: for a plugin without ST_FLAG_REAL_TIME, the host creates and destroys one
 *   instance while it checks the experiment file, so that create can refuse a bad config
 *   before anything runs. A plugin whose create has side effects (opening a port) must set
 *   ST_FLAG_REAL_TIME.
 * - Safety: safe_stop sets every pump to 0 and vents every valve. The host calls it on every
 *   way out of a trial, including after an error or a panic in the plugin; it must work in
 *   any state, and may be called more than once.
 * - Lifetime: the host never unloads the library.
 */
#ifndef SOFTTRACK_PLUGIN_V1_H
#define SOFTTRACK_PLUGIN_V1_H

#include <stddef.h>
#include <stdint.h>

#define SOFTTRACK_ABI_VERSION 1

typedef int32_t st_status;
#define ST_OK 0
#define ST_SENSOR 1    /* the sensor stream failed */
#define ST_ACTUATOR 2  /* a command could not be delivered */
#define ST_NOT_READY 3 /* the backend cannot start a trial now */
#define ST_ERROR 4     /* anything else; bad configuration on create */
#define ST_PANIC 5     /* the plugin caught a panic or an exception */

#define ST_FLAG_REAL_TIME 1u
#define ST_FLAG_SERIAL 2u

/* What the host knows of each joint: its model G(s) = gamma0 / (s^2 + gamma1 s + gamma2). */
typedef struct {
    double gamma0, gamma1, gamma2;
    double min_rad, max_rad;
} st_joint_model;

typedef struct {
    uint32_t struct_size; /* sizeof(st_create_args) */
    double period_s;      /* the control loop's period */
    st_joint_model joints[2]; /* [0] AB/AD, [1] F/E */
    const uint8_t *config; /* the experiment's backend.config table as TOML text, UTF-8 */
    size_t config_len;
} st_create_args;

#define ST_HAS_VELOCITY 1u
#define ST_HAS_TRUE_ANGLE 2u
#define ST_HAS_TRUE_VELOCITY 4u

typedef struct {
    double angle; /* measured, rad */
    double velocity, true_angle, true_velocity; /* valid where flags say so */
    uint32_t flags;
} st_joint_sample;

typedef struct {
    double time_s; /* since the trial started, on the backend's clock */
    st_joint_sample joints[2];
    uint32_t missed; /* samples skipped since the last read */
} st_sample;

typedef struct st_instance st_instance;

typedef struct {
    uint32_t abi_version; /* SOFTTRACK_ABI_VERSION */
    uint32_t struct_size; /* sizeof(st_vtable) */
    uint32_t flags;       /* ST_FLAG_* */
    st_status (*create)(const st_create_args *args, st_instance **out, char *error, size_t error_len);
    st_status (*reset)(st_instance *self, const double initial_rad[2], uint64_t seed);
    st_status (*read)(st_instance *self, st_sample *out);
    st_status (*write)(st_instance *self, const double pwm_percent[2]);
    st_status (*safe_stop)(st_instance *self);
    /* Copies the last failed call's message, NUL-terminated and cut to len, into buf;
       returns the message's full length in bytes. */
    size_t (*last_error)(const st_instance *self, char *buf, size_t len);
    void (*destroy)(st_instance *self);
} st_vtable;

const st_vtable *softtrack_backend_v1(void);

#endif
