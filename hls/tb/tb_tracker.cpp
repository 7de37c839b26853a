/* tb_tracker.cpp — C-simulation testbench of the target tracker: replays golden vectors
 * (written by spikefuse.export.tracker_golden) through tracker_step and compares every output
 * with the Python reference's.
 *
 * Usage: tb_tracker [--pos-tol PX] [--rel-tol R] FILE...    or    tb_tracker --self-test
 *   Flags, counts and times must be equal; positions within --pos-tol px (default 1e-6); the
 *   other reals (velocity, position std, manoeuvre probability, combined mean, covariance
 *   diagonal, model probabilities, box size) within --rel-tol (default 1e-9) relative to
 *   max(|expected|, 1).
 * Exit status: 0 when everything agreed, 1 on any mismatch, 2 on a usage, file or format error.
 * Prints the largest differences seen.
 *
 * The testbench itself is ordinary C++ (STL, heap); only the kernel must be synthesizable.
 */
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>

#include "spikefuse_tracker.h"
#include "tb_tokens.h"

namespace {

using tb::FormatError;
using tb::Tokens;

std::string str(long long v) { return std::to_string(v); }

std::string real_str(double v) {
    char buf[64];
    snprintf(buf, sizeof buf, "%.17g", v);
    return buf;
}

/* Largest differences of one kind of quantity. */
struct MaxDiff {
    const char *name;
    double abs = 0.0, rel = 0.0;
    void add(double got, double want) {
        const double d = fabs(got - want);
        const double scale = fabs(want) > 1.0 ? fabs(want) : 1.0;
        if (d > abs)
            abs = d;
        if (d / scale > rel)
            rel = d / scale;
    }
};

struct Report {
    long long checked = 0, failed = 0, steps = 0;
    int shown = 0;
    double pos_tol = 1e-6, rel_tol = 1e-9;
    MaxDiff position{"position (px)"}, velocity{"velocity (px/s)"}, std{"position_std (px)"},
        maneuver{"maneuver_probability"}, mean{"combined state"}, cov{"covariance diagonal"},
        mu{"model probabilities"}, box{"box_px"};
    void fail(const std::string &where, const std::string &what) {
        ++failed;
        if (shown++ < 20)
            printf("MISMATCH %s: %s\n", where.c_str(), what.c_str());
    }
    /* Both NaN, or within the tolerance. */
    bool close(double got, double want, bool is_position, MaxDiff &md) {
        ++checked;
        if (std::isnan(want) || std::isnan(got))
            return std::isnan(want) && std::isnan(got);
        md.add(got, want);
        const double d = fabs(got - want);
        if (is_position)
            return d <= pos_tol;
        const double scale = fabs(want) > 1.0 ? fabs(want) : 1.0;
        return d <= rel_tol * scale;
    }
    bool equal(long long got, long long want) {
        ++checked;
        return got == want;
    }
};

void run_tracker(Tokens &t, Report &rep) {
    t.expect("sequences");
    const long long n_seq = t.integer();
    long long n_steps_all = 0, n_found = 0;
    std::unique_ptr<sf_tracker_state_t> state(new sf_tracker_state_t);
    for (long long s = 0; s < n_seq; ++s) {
        t.expect("sequence");
        const long long n_steps = t.integer();
        const long long has_start = t.integer();
        const long long start_us = t.integer();
        t.expect("camera");
        sf_camera_t cam;
        cam.fx = t.real();
        cam.fy = t.real();
        cam.cx = t.real();
        cam.cy = t.real();
        t.expect("config");
        sf_tracker_config_t cfg;
        cfg.imm = (int32_t)t.integer();
        cfg.cv_accel_psd = t.real();
        cfg.ca_jerk_psd = t.real();
        cfg.mode_sojourn_s = t.real();
        cfg.init_velocity_std_px_s = t.real();
        cfg.init_accel_std_px_s2 = t.real();
        cfg.cnn_noise_floor_px = t.real();
        cfg.cnn_noise_box_frac = t.real();
        cfg.event_noise_floor_px = t.real();
        cfg.event_noise_box_frac = t.real();
        cfg.gate_chi2 = t.real();
        cfg.event_gate_chi2 = t.real();
        cfg.events_when = (int32_t)t.integer();
        cfg.reacquire_after = (int32_t)t.integer();
        cfg.max_misses = (int32_t)t.integer();
        cfg.max_coast_us = t.integer();
        cfg.max_position_std_px = t.real();
        cfg.history_us = t.integer();
        cfg.default_box_px = t.real();
        if (has_start)
            tracker_init_at(state.get(), start_us);
        else
            tracker_init(state.get());
        for (long long k = 0; k < n_steps; ++k) {
            const std::string where = t.path() + " sequence " + str(s) + " step " + str(k);
            t.expect("step");
            const long long t_us = t.integer();
            const long long n_cnn = t.integer();
            const long long has_event = t.integer();
            if (n_cnn < 0 || n_cnn > TRACKER_MAX_CNN)
                throw FormatError{where + ": more than TRACKER_MAX_CNN CNN results"};
            t.expect("ego");
            sf_ego_t ego;
            for (double &w : ego.omega)
                w = t.real();
            ego.has_translation = (int32_t)t.integer();
            for (double &v : ego.velocity)
                v = t.real();
            ego.depth_m = t.real();
            sf_tracker_cnn_t cnn[TRACKER_MAX_CNN];
            for (long long c = 0; c < n_cnn; ++c) {
                t.expect("cnn");
                sf_tracker_cnn_t &r = cnn[c];
                r.frame_t_us = t.integer();
                r.found = (int32_t)t.integer();
                r.x = t.real();
                r.y = t.real();
                r.has_box = (int32_t)t.integer();
                r.x0 = t.real();
                r.y0 = t.real();
                r.x1 = t.real();
                r.y1 = t.real();
            }
            sf_measurement_t event;
            if (has_event) {
                t.expect("event");
                event.t_us = t_us;
                event.x = t.real();
                event.y = t.real();
                event.sigma_px = t.real();
            }
            t.expect("out");
            const long long w_found = t.integer();
            const double wx = t.real(), wy = t.real(), wvx = t.real(), wvy = t.real();
            const double wstd = t.real(), wman = t.real();
            const long long w_ev = t.integer(), w_acc = t.integer(), w_stale = t.integer(),
                            w_data_t = t.integer();
            t.expect("est");
            double w_est[14];
            for (double &v : w_est)
                v = t.real();
            t.expect("state");
            const long long w_misses = t.integer(), w_outside = t.integer(),
                            w_last_cnn = t.integer();
            const double w_box = t.real();
            const long long w_n_hist = t.integer(), w_hist0 = t.integer();

            ++rep.steps;
            sf_track_output_t out;
            const int rc = tracker_step(state.get(), (int64_t)t_us, &ego, &cam, &cfg, cnn,
                                        (int32_t)n_cnn, has_event ? &event : nullptr, &out);
            if (rc != TRACKER_OK) {
                rep.fail(where, "tracker_step returned " + str(rc));
                continue;
            }
            std::string bad;
            const bool found_ok = rep.equal(out.found, w_found);
            if (!found_ok)
                bad += " found " + str(out.found) + " != " + str(w_found) + ";";
            if (!rep.equal(out.event_accepted, w_ev))
                bad += " event_accepted " + str(out.event_accepted) + " != " + str(w_ev) + ";";
            if (!rep.equal(out.cnn_accepted, w_acc))
                bad += " cnn_accepted " + str(out.cnn_accepted) + " != " + str(w_acc) + ";";
            if (!rep.equal(out.stale_cnn, w_stale))
                bad += " stale_cnn " + str(out.stale_cnn) + " != " + str(w_stale) + ";";
            if (!rep.equal(out.data_t_us, w_data_t))
                bad += " data_t_us " + str(out.data_t_us) + " != " + str(w_data_t) + ";";
            if (!rep.equal(state->misses, w_misses) || !rep.equal(state->outside_gate, w_outside)
                || !rep.equal(state->last_cnn_t_us, w_last_cnn) ||
                !rep.equal(state->count, w_n_hist))
                bad += " state (misses " + str(state->misses) + ", outside " +
                       str(state->outside_gate) + ", last_cnn " + str(state->last_cnn_t_us) +
                       ", history " + str(state->count) + ") != (" + str(w_misses) + ", " +
                       str(w_outside) + ", " + str(w_last_cnn) + ", " + str(w_n_hist) + ");";
            if (state->count >= 1 && !rep.equal(state->history[state->head].t_us, w_hist0))
                bad += " history start " + str(state->history[state->head].t_us) + " != " +
                       str(w_hist0) + ";";
            if (state->overflow != 0)
                bad += " fixed sizes exceeded (overflow " + str(state->overflow) + ");";
            if (!rep.close(state->box_px, w_box, false, rep.box))
                bad += " box_px " + real_str(state->box_px) + " != " + real_str(w_box) + ";";
            if (found_ok) {
                n_found += out.found ? 1 : 0;
                if (!rep.close(out.x, wx, true, rep.position) ||
                    !rep.close(out.y, wy, true, rep.position))
                    bad += " position (" + real_str(out.x) + ", " + real_str(out.y) + ") != (" +
                           real_str(wx) + ", " + real_str(wy) + ");";
                if (!rep.close(out.vx, wvx, false, rep.velocity) ||
                    !rep.close(out.vy, wvy, false, rep.velocity))
                    bad += " velocity (" + real_str(out.vx) + ", " + real_str(out.vy) +
                           ") != (" + real_str(wvx) + ", " + real_str(wvy) + ");";
                if (!rep.close(out.position_std_px, wstd, false, rep.std))
                    bad += " position_std " + real_str(out.position_std_px) + " != " +
                           real_str(wstd) + ";";
                if (!rep.close(out.maneuver_probability, wman, false, rep.maneuver))
                    bad += " maneuver " + real_str(out.maneuver_probability) + " != " +
                           real_str(wman) + ";";
                double x[TRACKER_STATE_DIM], p[TRACKER_STATE_DIM][TRACKER_STATE_DIM];
                const int has = tracker_combined(state.get(), x, p);
                if (has != (int)out.found) {
                    bad += " tracker_combined disagrees with found;";
                } else if (has) {
                    const sf_gaussians_t *e = tracker_estimate(state.get());
                    const double mu1 = e->n_models == 2 ? e->mu[1] : 0.0;
                    bool ok = true;
                    for (int i = 0; i < TRACKER_STATE_DIM; ++i) {
                        ok = rep.close(x[i], w_est[i], i < 2, rep.mean) && ok;
                        ok = rep.close(p[i][i], w_est[6 + i], false, rep.cov) && ok;
                    }
                    ok = rep.close(e->mu[0], w_est[12], false, rep.mu) && ok;
                    ok = rep.close(mu1, w_est[13], false, rep.mu) && ok;
                    if (!ok)
                        bad += " combined estimate (mean, covariance diagonal or model "
                               "probabilities) differs;";
                }
            }
            if (!bad.empty())
                rep.fail(where, bad);
        }
        n_steps_all += n_steps;
    }
    if (!t.done())
        throw FormatError{t.path() + ": trailing data"};
    printf("%s: %lld tracker sequences, %lld steps, %lld with a track\n", t.path().c_str(),
           n_seq, n_steps_all, n_found);
}

/* TrackerConfig() */
sf_tracker_config_t default_config() {
    sf_tracker_config_t c;
    c.imm = 1;
    c.cv_accel_psd = 2.0e5;
    c.ca_jerk_psd = 5.0e8;
    c.mode_sojourn_s = 0.5;
    c.init_velocity_std_px_s = 200.0;
    c.init_accel_std_px_s2 = 500.0;
    c.cnn_noise_floor_px = 2.0;
    c.cnn_noise_box_frac = 0.08;
    c.event_noise_floor_px = 3.0;
    c.event_noise_box_frac = 0.25;
    c.gate_chi2 = 9.21;
    c.event_gate_chi2 = 9.21;
    c.events_when = 0;
    c.reacquire_after = 2;
    c.max_misses = 4;
    c.max_coast_us = 1000000;
    c.max_position_std_px = 80.0;
    c.history_us = 600000;
    c.default_box_px = 20.0;
    return c;
}

/* What golden vectors cannot show (the Python has neither): the error codes leave the state
 * as it was, and the fixed-size history drops its oldest entry and counts the overflow. */
int self_test() {
    int failed = 0;
    auto check = [&failed](bool ok, const char *what) {
        if (!ok) {
            ++failed;
            printf("SELF-TEST FAILED: %s\n", what);
        }
    };
    std::unique_ptr<sf_tracker_state_t> st(new sf_tracker_state_t);
    sf_tracker_config_t cfg = default_config();
    const sf_camera_t cam = {320.0, 320.0, 320.0, 240.0};
    sf_ego_t ego = {{0.0, 0.1, 0.0}, 0, {0.0, 0.0, 0.0}, 0.0};
    sf_tracker_cnn_t cnn[TRACKER_MAX_CNN + 1];
    for (auto &r : cnn)
        r = {500, 1, 300.0, 200.0, 1, 290.0, 190.0, 310.0, 210.0};
    sf_track_output_t out;
    tracker_init_at(st.get(), 0);
    check(tracker_step(st.get(), 1000, &ego, &cam, &cfg, cnn, 1, nullptr, &out) == TRACKER_OK &&
              out.found && out.cnn_accepted == 1 && st->count == 2,
          "a detection starts a track");
    const std::unique_ptr<sf_tracker_state_t> copy(new sf_tracker_state_t(*st));
    const auto same = [&]() { return memcmp(copy.get(), st.get(), sizeof *copy) == 0; };
    check(tracker_step(st.get(), 1000, &ego, &cam, &cfg, cnn, 0, nullptr, &out) ==
                  TRACKER_ERR_TIME && same(),
          "a step not after the previous one is refused, the state kept");
    cnn[0].frame_t_us = 2001;
    check(tracker_step(st.get(), 2000, &ego, &cam, &cfg, cnn, 1, nullptr, &out) ==
                  TRACKER_ERR_FUTURE_FRAME && same(),
          "a detection captured after the step is refused, the state kept");
    cnn[0].found = 0;
    cnn[0].frame_t_us = 2000; /* a miss, captured at the step (a later one is refused too) */
    check(tracker_step(st.get(), 2000, &ego, &cam, &cfg, cnn, TRACKER_MAX_CNN + 1, nullptr,
                       &out) == TRACKER_ERR_TOO_MANY && same(),
          "more than TRACKER_MAX_CNN results are refused, the state kept");
    check(tracker_step(st.get(), 2000, &ego, &cam, &cfg, cnn, 1, nullptr, &out) == TRACKER_OK &&
              st->misses == 1 && st->overflow == 0,
          "a miss is counted");
    cfg.history_us = 1000000000;
    cfg.max_misses = 1000;
    const sf_measurement_t ev = {0, 300.0, 200.0, 3.0};
    int64_t t = 2000;
    for (int k = 0; k < TRACKER_HISTORY + 10; ++k) {
        t += 1000;
        tracker_step(st.get(), t, &ego, &cam, &cfg, cnn, 0, &ev, &out);
    }
    check(st->count == TRACKER_HISTORY && st->overflow == 13 && out.found,
          "a full history drops its oldest entry and counts it");
    printf("%s: self-test\n", failed ? "FAIL" : "PASS");
    return failed ? 1 : 0;
}

} // namespace

int main(int argc, char **argv) {
    Report rep;
    int n_files = 0;
    try {
        for (int i = 1; i < argc; ++i) {
            const std::string a = argv[i];
            if (a == "--self-test")
                return self_test();
            if (a == "--pos-tol" || a == "--rel-tol") {
                if (i + 1 >= argc) {
                    fprintf(stderr, "usage: %s [--pos-tol PX] [--rel-tol R] FILE...\n",
                            argv[0]);
                    return 2;
                }
                const double v = strtod(argv[++i], nullptr);
                (a == "--pos-tol" ? rep.pos_tol : rep.rel_tol) = v;
                continue;
            }
            Tokens t(argv[i]);
            std::string magic = t.word();
            magic += " " + t.word();
            if (magic != "spikefuse-golden-tracker 1")
                throw FormatError{a + ": not a spikefuse golden tracker file"};
            run_tracker(t, rep);
            ++n_files;
        }
    } catch (const FormatError &e) {
        fprintf(stderr, "ERROR %s\n", e.what.c_str());
        return 2;
    }
    if (n_files == 0) {
        fprintf(stderr, "usage: %s [--pos-tol PX] [--rel-tol R] FILE...\n", argv[0]);
        return 2;
    }
    const MaxDiff *all[] = {&rep.position, &rep.velocity, &rep.std,  &rep.maneuver,
                            &rep.mean,     &rep.cov,      &rep.mu,   &rep.box};
    for (const MaxDiff *m : all)
        printf("max diff %-22s abs %.3e  rel %.3e\n", m->name, m->abs, m->rel);
    if (rep.failed) {
        printf("FAIL: %lld of %lld steps mismatched (%lld checks; tolerances: position %.1e "
               "px, relative %.1e)\n",
               rep.failed, rep.steps, rep.checked, rep.pos_tol, rep.rel_tol);
        return 1;
    }
    printf("PASS: %lld checks within tolerance (position %.1e px, relative %.1e)\n", rep.checked,
           rep.pos_tol, rep.rel_tol);
    return 0;
}
