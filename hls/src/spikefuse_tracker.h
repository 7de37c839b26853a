/* spikefuse_tracker.h — interface of the target tracker step, a port of
 * spikefuse.fusion.kalman.tracker_step (IMM Kalman filter, CV + CA models on the state
 * [x, y, vx, vy, ax, ay] in image px, the camera's motion field in the prediction, delayed CNN
 * detections applied as of their capture by restoring the stored history and replaying it).
 *
 * Plain C++17, fixed-size arrays, no dynamic memory or STL, IEEE double like the Python; it does
 * not depend on sf_params.h. Build with -ffp-contract=off (no FMA) so that every rounding is the
 * one of the written operation. numpy's BLAS / LAPACK calls (matrix products, 2x2 solves,
 * eigvalsh) are written out as plain loops, so results agree with Python to rounding
 * (~1e-12 relative), not bit for bit.
 *
 * Fixed sizes (the Python has none): the history holds at most TRACKER_HISTORY steps (the
 * oldest is dropped when a step would exceed it) and each step's interval at most
 * TRACKER_MAX_CNN CNN detections (a detection that would exceed it is dropped and counted in
 * stale_cnn). Both events are counted in sf_tracker_state_t.overflow; with overflow == 0 the
 * results are those of the Python. TRACKER_HISTORY must exceed history_us / (step period) + 1.
 */
#ifndef SPIKEFUSE_TRACKER_H
#define SPIKEFUSE_TRACKER_H

#include <stdint.h>

#define TRACKER_HISTORY 256  /* most steps kept (ring) */
#define TRACKER_MAX_CNN 4    /* most CNN results per step, and detections per history interval */
#define TRACKER_STATE_DIM 6  /* x, y, vx, vy, ax, ay */
#define TRACKER_MODELS 2     /* CV, CA */

/* Return codes of tracker_step (on an error the state is left unchanged). */
#define TRACKER_OK 0
#define TRACKER_ERR_TIME 1         /* t_us not after the previous step (Python: ValueError) */
#define TRACKER_ERR_FUTURE_FRAME 2 /* a found CNN result captured after t_us (Python fails
                                      with an IndexError) */
#define TRACKER_ERR_TOO_MANY 3     /* n_cnn outside 0..TRACKER_MAX_CNN */

/* Pinhole intrinsics, px (motion.Camera). */
typedef struct {
    double fx, fy, cx, cy;
} sf_camera_t;

/* TrackerConfig: the same fields, the same units. */
typedef struct {
    int32_t imm; /* 1: CV + CA; 0: CV alone */
    double cv_accel_psd;
    double ca_jerk_psd;
    double mode_sojourn_s;
    double init_velocity_std_px_s;
    double init_accel_std_px_s2;
    double cnn_noise_floor_px;
    double cnn_noise_box_frac;
    double event_noise_floor_px;
    double event_noise_box_frac;
    double gate_chi2;       /* CNN detections */
    double event_gate_chi2; /* event measurements */
    int32_t events_when; /* 0 "always", 1 "cnn_missing", 2 "never" */
    int32_t reacquire_after;
    int32_t max_misses;
    int64_t max_coast_us;
    double max_position_std_px;
    int64_t history_us;
    double default_box_px;
} sf_tracker_config_t;

/* EgoMotion: the gyro's angular velocity (rad/s, camera frame) over the interval ending at the
 * step; has_translation = 0: velocity / depth None (rotation only). A depth that is not finite
 * or <= 0 leaves the translational part out, as motion_field does. */
typedef struct {
    double omega[3];
    int32_t has_translation;
    double velocity[3];
    double depth_m;
} sf_ego_t;

/* Measurement: position (px) taken at t_us with standard deviation sigma_px per axis. */
typedef struct {
    int64_t t_us;
    double x, y;
    double sigma_px;
} sf_measurement_t;

/* Gaussians: the IMM's per-model means, covariances and probabilities (n_models 2 with imm,
 * else 1). */
typedef struct {
    int32_t n_models;
    double x[TRACKER_MODELS][TRACKER_STATE_DIM];
    double P[TRACKER_MODELS][TRACKER_STATE_DIM][TRACKER_STATE_DIM];
    double mu[TRACKER_MODELS];
} sf_gaussians_t;

/* HistoryEntry: one past step. */
typedef struct {
    int64_t t_us;
    sf_ego_t ego;         /* held over the interval ending here */
    int32_t has_estimate; /* 0: no track after this step */
    sf_gaussians_t est;
    int32_t n_cnn; /* CNN measurements applied inside the interval ending here, in time order */
    sf_measurement_t cnn[TRACKER_MAX_CNN];
    int32_t has_event; /* the event measurement offered at this step */
    sf_measurement_t event;
    int32_t event_used; /* it passed the gate and was applied */
} sf_history_entry_t;

/* TrackState. The estimate and the time are those of the newest history entry (the Python
 * state's estimate and t_us always equal its last entry's). */
typedef struct {
    int32_t started; /* 0: TrackState() (the first step starts the history 1 us before it) */
    double box_px;
    int64_t last_cnn_t_us;
    int32_t misses;
    int32_t outside_gate;
    int32_t head;  /* ring index of the oldest entry */
    int32_t count; /* entries held, >= 1 once started */
    uint32_t overflow; /* fixed sizes exceeded (see the file comment); 0: results as Python's */
    sf_history_entry_t history[TRACKER_HISTORY];
} sf_tracker_state_t;

/* CnnResult as the tracker uses it (available_t_us and score are not used). */
typedef struct {
    int64_t frame_t_us;
    int32_t found;
    double x, y;
    int32_t has_box;
    double x0, y0, x1, y1;
} sf_tracker_cnn_t;

/* TrackOutput. */
typedef struct {
    int32_t found;
    double x, y;   /* NaN without a track */
    double vx, vy; /* NaN without a track */
    double position_std_px; /* NaN without a track */
    double maneuver_probability; /* 0 with imm = 0 or without a track */
    int32_t event_accepted;
    int32_t cnn_accepted;
    int32_t stale_cnn;
    int64_t data_t_us;
} sf_track_output_t;

/* TrackState(): no step yet. */
void tracker_init(sf_tracker_state_t *state);

/* initial_state(start_us): no track, a history starting at start_us. */
void tracker_init_at(sf_tracker_state_t *state, int64_t start_us);

/* One step at t_us (tracker_step): the step joins the history (prediction with ego, then the
 * gated event measurement, taken at t_us), the CNN results handed over now (cnn[0 .. n_cnn-1],
 * in the order they became available) are applied as of their capture with a replay of the
 * history since, the history loses what is older than history_us, and a track that can no
 * longer be trusted ends. event: NULL for none (its t_us is ignored; the step's is used).
 * Returns TRACKER_OK or a TRACKER_ERR_* code (state and out then untouched). */
int tracker_step(sf_tracker_state_t *state, int64_t t_us, const sf_ego_t *ego,
                 const sf_camera_t *camera, const sf_tracker_config_t *config,
                 const sf_tracker_cnn_t cnn[TRACKER_MAX_CNN], int32_t n_cnn,
                 const sf_measurement_t *event, sf_track_output_t *out);

/* The IMM's combined mean x[6] and covariance p[6][6] now (combine); returns 0 (and leaves
 * them untouched) without a track, else 1. */
int tracker_combined(const sf_tracker_state_t *state, double x[TRACKER_STATE_DIM],
                     double p[TRACKER_STATE_DIM][TRACKER_STATE_DIM]);

/* The newest estimate (NULL without a track). */
const sf_gaussians_t *tracker_estimate(const sf_tracker_state_t *state);

#endif /* SPIKEFUSE_TRACKER_H */
