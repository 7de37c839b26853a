/* tb_spikefuse.cpp — C-simulation testbench: replays golden vectors (written by
 * spikefuse.export.golden) through spikefuse_epoch and spikefuse_fusion_step and compares every
 * output with the Python reference's, bit for bit.
 *
 * Usage: tb_spikefuse FILE...   (each a spikefuse-golden-filter or spikefuse-golden-fusion file)
 * Exit status: 0 when everything matched, 1 on any mismatch, 2 on a usage, file or format error
 * (including filter vectors made for other sf_params.h constants).
 *
 * The testbench itself is ordinary C++ (STL, heap); only the kernels must be synthesizable.
 */
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "sf_encode.h"
#include "spikefuse.h"
#include "tb_tokens.h"

namespace {

using tb::FormatError;
using tb::Tokens;

bool same_bits(double a, double b) { return std::memcmp(&a, &b, sizeof a) == 0; }

std::vector<long long> rle_expand(Tokens &t, size_t n) {
    const long long runs = t.integer();
    std::vector<long long> out;
    out.reserve(n);
    for (long long r = 0; r < runs; ++r) {
        const long long count = t.integer(), value = t.integer();
        for (long long i = 0; i < count; ++i)
            out.push_back(value);
    }
    if (out.size() != n)
        throw FormatError{t.path() + ": run-length data covers " + std::to_string(out.size()) +
                          " pixels, expected " + std::to_string(n)};
    return out;
}

void check_param(const Tokens &t, const char *name, long long got, long long want) {
    if (got != want)
        throw FormatError{t.path() + ": vectors were made for " + name + " = " +
                          std::to_string(got) + " but sf_params.h has " + std::to_string(want) +
                          " (regenerate or rebuild)"};
}

template <typename T>
void check_table(Tokens &t, const char *name, const T *table, long long size) {
    check_param(t, name, t.integer(), size);
    for (long long i = 0; i < size; ++i)
        check_param(t, name, t.integer(), (long long)table[i]);
}

struct Report {
    long long checked = 0, failed = 0;
    int shown = 0;
    void fail(const std::string &where, const std::string &what) {
        ++failed;
        if (shown++ < 20)
            printf("MISMATCH %s: %s\n", where.c_str(), what.c_str());
    }
};

std::string str(long long v) { return std::to_string(v); }

void run_filter(Tokens &t, Report &rep) {
    t.expect("params");
    check_param(t, "SF_WIDTH", t.integer(), SF_WIDTH);
    check_param(t, "SF_HEIGHT", t.integer(), SF_HEIGHT);
    check_param(t, "SF_SPAN", t.integer(), SF_SPAN);
    check_param(t, "SF_BINARIZE", t.integer(), SF_BINARIZE);
    check_param(t, "SF_POLARITY", t.integer(), SF_POLARITY);
    check_param(t, "SF_HIST_BIN", t.integer(), SF_HIST_BIN);
    check_param(t, "SF_MIN_ACTIVITY", t.integer(), SF_MIN_ACTIVITY);
    check_param(t, "SF_EPOCH_US", t.integer(), SF_EPOCH_US);
    if (!same_bits(t.real(), SF_VELOCITY_STEP_PX) || !same_bits(t.real(), SF_DEPTH_STEP_M))
        throw FormatError{t.path() + ": velocity/depth steps differ from sf_params.h"};
    check_param(t, "SF_FRAC_BITS", t.integer(), SF_FRAC_BITS);
    check_param(t, "SF_THETA_Q", t.integer(), SF_THETA_Q);
    check_table(t, "SF_W_H", SF_W_H, SF_SPAN);
    check_table(t, "SF_W_V", SF_W_V, SF_SPAN);
    check_table(t, "SF_V_Q", SF_V_Q, SF_K_V + 1);
    check_table(t, "SF_D_Q", SF_D_Q, SF_K_D + 1);

    /* encoder probes */
    t.expect("velocity_samples");
    for (long long i = 0, n = t.integer(); i < n; ++i) {
        const double v = t.real();
        const long long want = t.integer();
        ++rep.checked;
        if ((long long)sf_velocity_bin(v) != want)
            rep.fail("velocity encoder", "v = " + std::to_string(v) + ": bin " +
                                             str(sf_velocity_bin(v)) + ", expected " + str(want));
    }
    t.expect("depth_samples");
    for (long long i = 0, n = t.integer(); i < n; ++i) {
        const double d = t.real();
        const long long want = t.integer();
        ++rep.checked;
        if ((long long)sf_depth_bin(d) != want)
            rep.fail("depth encoder", "d = " + std::to_string(d) + ": bin " +
                                          str(sf_depth_bin(d)) + ", expected " + str(want));
    }

    t.expect("epochs");
    const long long n_epochs = t.integer();
    std::vector<sf_event_t> events;
    std::vector<uint8_t> dbin(SF_PADDED_PIXELS), maps(SF_PADDED_PIXELS);
    uint32_t row_hist[SF_N_ROW_BINS], col_hist[SF_N_COL_BINS];
    const size_t hw = (size_t)SF_WIDTH * SF_HEIGHT;
    long long total_events = 0;
    for (long long ep = 0; ep < n_epochs; ++ep) {
        t.expect("epoch");
        const std::string where = t.path() + " epoch " + str(t.integer());
        const long long n = t.integer();
        if (n > SF_MAX_EVENTS)
            throw FormatError{where + ": " + str(n) + " events > SF_MAX_EVENTS"};
        const double v_h = t.real(), v_v = t.real();
        const long long kv_h = t.integer(), kv_v = t.integer(), has_depth = t.integer();
        rep.checked += 2;
        if ((long long)sf_velocity_bin(v_h) != kv_h)
            rep.fail(where, "velocity encoder v_h bin " + str(sf_velocity_bin(v_h)) + " != " +
                                str(kv_h));
        if ((long long)sf_velocity_bin(v_v) != kv_v)
            rep.fail(where, "velocity encoder v_v bin " + str(sf_velocity_bin(v_v)) + " != " +
                                str(kv_v));
        events.resize((size_t)(n > 0 ? n : 1));
        for (long long i = 0; i < n; ++i) {
            const long long x = t.integer(), y = t.integer(), p = t.integer();
            if (x < 0 || x >= SF_WIDTH || y < 0 || y >= SF_HEIGHT)
                throw FormatError{where + ": event outside the sensor"};
            events[(size_t)i].x = (uint16_t)x;
            events[(size_t)i].y = (uint16_t)y;
            events[(size_t)i].p = (uint8_t)p;
        }
        total_events += n;
        std::fill(dbin.begin(), dbin.end(), 0);
        if (has_depth) {
            t.expect("depth_bins_rle");
            const std::vector<long long> bins = rle_expand(t, hw);
            for (size_t k = 0; k < hw; ++k)
                dbin[(k / SF_WIDTH) * SF_WORDS * SF_LANES + k % SF_WIDTH] = (uint8_t)bins[k];
        }
        t.expect("expect");
        const long long found = t.integer(), x2 = t.integer(), y2 = t.integer(),
                        n_s3 = t.integer();
        t.expect("row_hist");
        check_param(t, "SF_N_ROW_BINS", t.integer(), SF_N_ROW_BINS);
        std::vector<long long> want_rows(SF_N_ROW_BINS), want_cols(SF_N_COL_BINS);
        for (auto &v : want_rows)
            v = t.integer();
        t.expect("col_hist");
        check_param(t, "SF_N_COL_BINS", t.integer(), SF_N_COL_BINS);
        for (auto &v : want_cols)
            v = t.integer();
        t.expect("maps_rle");
        const std::vector<long long> want_maps = rle_expand(t, hw);

        sf_result_t res;
        spikefuse_epoch(events.data(), (uint32_t)n, (uint32_t)kv_h, (uint32_t)kv_v,
                        (uint32_t)has_depth, dbin.data(), &res, row_hist, col_hist, maps.data());

        rep.checked += 4;
        if ((long long)res.found != found)
            rep.fail(where, "found " + str(res.found) + ", expected " + str(found));
        if ((long long)res.n_s3 != n_s3)
            rep.fail(where, "n_s3 " + str(res.n_s3) + ", expected " + str(n_s3));
        if ((long long)res.x2 != x2 || (long long)res.y2 != y2)
            rep.fail(where, "position*2 (" + str(res.x2) + ", " + str(res.y2) + "), expected (" +
                                str(x2) + ", " + str(y2) + ")");
        for (int i = 0; i < SF_N_ROW_BINS; ++i) {
            ++rep.checked;
            if ((long long)row_hist[i] != want_rows[(size_t)i])
                rep.fail(where, "row_hist[" + str(i) + "] " + str(row_hist[i]) + ", expected " +
                                    str(want_rows[(size_t)i]));
        }
        for (int i = 0; i < SF_N_COL_BINS; ++i) {
            ++rep.checked;
            if ((long long)col_hist[i] != want_cols[(size_t)i])
                rep.fail(where, "col_hist[" + str(i) + "] " + str(col_hist[i]) + ", expected " +
                                    str(want_cols[(size_t)i]));
        }
        long long bad_pixels = 0;
        size_t first_bad = 0;
        for (size_t k = 0; k < hw; ++k) {
            const uint8_t got = maps[(k / SF_WIDTH) * SF_WORDS * SF_LANES + k % SF_WIDTH];
            if ((long long)got != want_maps[k] && bad_pixels++ == 0)
                first_bad = k;
        }
        rep.checked += (long long)hw;
        if (bad_pixels)
            rep.fail(where, str(bad_pixels) + " layer-map pixels differ, first at (x " +
                                str((long long)(first_bad % SF_WIDTH)) + ", y " +
                                str((long long)(first_bad / SF_WIDTH)) + ")");
    }
    if (!t.done())
        throw FormatError{t.path() + ": trailing data"};
    printf("%s: %lld filter epochs, %lld events (sensor %dx%d, span %d, F = %d, %d lanes)\n",
           t.path().c_str(), n_epochs, total_events, SF_WIDTH, SF_HEIGHT, SF_SPAN, SF_FRAC_BITS,
           SF_LANES);
}

void run_fusion(Tokens &t, Report &rep) {
    t.expect("sequences");
    const long long n_seq = t.integer();
    long long n_steps_all = 0;
    for (long long s = 0; s < n_seq; ++s) {
        t.expect("sequence");
        const long long n_steps = t.integer();
        t.expect("config");
        sf_fusion_config_t cfg;
        cfg.snn_radius_px = t.real();
        cfg.anchor_radius_px = t.real();
        cfg.suspicion_threshold = (int32_t)t.integer();
        cfg.suspicion_max = (int32_t)t.integer();
        cfg.suspicion_with_anchor = (int32_t)t.integer();
        cfg.consistent_output_snn = (int32_t)t.integer();
        cfg.anchor_follows_snn = (int32_t)t.integer();
        cfg.inconsistent_output_anchor = (int32_t)t.integer();
        cfg.miss_drops_anchor = (int32_t)t.integer();
        cfg.miss_resets_suspicion = (int32_t)t.integer();
        cfg.anchor_max_age_us = t.integer();
        cfg.trust_window = (int32_t)t.integer();
        cfg.trust_min_agreements = (int32_t)t.integer();
        cfg.trust_unchecked = (int32_t)t.integer();
        sf_fusion_state_t state;
        sf_fusion_init(&state);
        for (long long k = 0; k < n_steps; ++k) {
            const std::string where = t.path() + " sequence " + str(s) + " step " + str(k);
            t.expect("step");
            const long long t_us = t.integer();
            const int32_t snn_found = (int32_t)t.integer();
            const double sx = t.real(), sy = t.real();
            const long long n_cnn = t.integer();
            if (n_cnn > SF_MAX_CNN)
                throw FormatError{where + ": more than SF_MAX_CNN CNN results"};
            sf_cnn_result_t cnn[SF_MAX_CNN];
            for (long long c = 0; c < n_cnn; ++c) {
                t.expect("cnn");
                sf_cnn_result_t &r = cnn[c];
                r.frame_t_us = t.integer();
                r.available_t_us = t.integer();
                r.found = (int32_t)t.integer();
                r.x = t.real();
                r.y = t.real();
                r.has_box = (int32_t)t.integer();
                r.x0 = t.real();
                r.y0 = t.real();
                r.x1 = t.real();
                r.y1 = t.real();
                r.score = t.real();
            }
            t.expect("out");
            const long long w_found = t.integer();
            const double wx = t.real(), wy = t.real();
            const long long w_source = t.integer(), w_susp = t.integer(), w_req = t.integer(),
                            w_cons = t.integer(), w_trusted = t.integer();
            t.expect("state");
            const long long s_susp = t.integer(), s_has_anchor = t.integer();
            const double s_ax = t.real(), s_ay = t.real();
            const long long s_at = t.integer();
            const double s_area = t.real();
            const long long s_has_prev = t.integer();
            const double s_px = t.real(), s_py = t.real();
            const long long s_checks = t.integer(), s_agreements = t.integer();

            sf_fused_t out;
            spikefuse_fusion_step(&state, snn_found, sx, sy, (int64_t)t_us, &cfg, cnn,
                                  (int32_t)n_cnn, &out);
            ++rep.checked;
            bool ok = out.found == w_found && out.source == w_source &&
                      out.suspicion == w_susp && out.request_cnn == w_req &&
                      out.snn_consistent == w_cons && out.snn_trusted == w_trusted;
            if (ok && out.found)
                ok = same_bits(out.x, wx) && same_bits(out.y, wy);
            ok = ok && state.suspicion == s_susp && state.has_anchor == s_has_anchor &&
                 state.anchor_t_us == s_at && same_bits(state.anchor_area_px2, s_area) &&
                 state.has_prev == s_has_prev && state.trust_checks == s_checks &&
                 (long long)state.trust_agreements == s_agreements;
            if (ok && state.has_anchor)
                ok = same_bits(state.anchor_x, s_ax) && same_bits(state.anchor_y, s_ay);
            if (ok && state.has_prev)
                ok = same_bits(state.prev_x, s_px) && same_bits(state.prev_y, s_py);
            if (!ok) {
                char buf[512];
                snprintf(buf, sizeof buf,
                         "out (found %d src %d susp %d req %d cons %d trusted %d x %.17g y %.17g) "
                         "expected (%lld %lld %lld %lld %lld %lld %.17g %.17g); state anchor %d "
                         "(%.17g, %.17g) t %lld trust %d/%u expected %lld (%.17g, %.17g) t %lld "
                         "trust %lld/%lld",
                         out.found, out.source, out.suspicion, out.request_cnn,
                         out.snn_consistent, out.snn_trusted, out.x, out.y, w_found, w_source,
                         w_susp, w_req, w_cons, w_trusted, wx, wy, state.has_anchor,
                         state.anchor_x, state.anchor_y, (long long)state.anchor_t_us,
                         state.trust_checks, state.trust_agreements, s_has_anchor, s_ax, s_ay,
                         s_at, s_checks, s_agreements);
                rep.fail(where, buf);
            }
        }
        n_steps_all += n_steps;
    }
    if (!t.done())
        throw FormatError{t.path() + ": trailing data"};
    printf("%s: %lld fusion sequences, %lld steps\n", t.path().c_str(), n_seq, n_steps_all);
}

} // namespace

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: %s GOLDEN_FILE...\n", argv[0]);
        return 2;
    }
    Report rep;
    try {
        for (int i = 1; i < argc; ++i) {
            Tokens t(argv[i]);
            std::string magic = t.word();
            magic += " " + t.word();
            if (magic == "spikefuse-golden-filter 1")
                run_filter(t, rep);
            else if (magic == "spikefuse-golden-fusion 2")
                run_fusion(t, rep);
            else if (magic == "spikefuse-golden-fusion 1")
                throw FormatError{std::string(argv[i]) + ": fusion vectors of format 1 (before "
                                  "the SNN-trust check); regenerate them with this spikefuse"};
            else
                throw FormatError{std::string(argv[i]) + ": not a spikefuse golden file"};
        }
    } catch (const FormatError &e) {
        fprintf(stderr, "ERROR %s\n", e.what.c_str());
        return 2;
    }
    if (rep.failed) {
        printf("FAIL: %lld of %lld checks mismatched\n", rep.failed, rep.checked);
        return 1;
    }
    printf("PASS: %lld checks, all bit-exact\n", rep.checked);
    return 0;
}
