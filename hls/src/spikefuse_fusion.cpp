/* spikefuse_fusion.cpp — Algorithm 2, a line-by-line port of
 * spikefuse.fusion.tracker.fusion_step (same operations in the same order, IEEE double, so the
 * results are bit-identical to Python's; build without FMA contraction: -ffp-contract=off).
 *
 * Runs once per epoch (a few dozen operations): latency is negligible beside the filter's scan,
 * so it is not pipelined.
 */
#include "spikefuse.h"

static inline double sf_max0(double v) {
    /* Python's max(0.0, v): v if v > 0.0 else 0.0 (NaN -> 0.0). */
    return v > 0.0 ? v : 0.0;
}

/* dx*dx + dy*dy <= r*r, as tracker.within. */
static inline bool sf_within(double ax, double ay, double bx, double by, double r) {
    const double dx = ax - bx;
    const double dy = ay - by;
    return dx * dx + dy * dy <= r * r;
}

void sf_fusion_init(sf_fusion_state_t *state) {
    state->suspicion = 0;
    state->has_anchor = 0;
    state->anchor_x = 0.0;
    state->anchor_y = 0.0;
    state->anchor_t_us = 0;
    state->anchor_area_px2 = 0.0;
    state->has_prev = 0;
    state->prev_x = 0.0;
    state->prev_y = 0.0;
    state->trust_checks = 0;
    state->trust_agreements = 0u;
}

/* FusionState.snn_trusted: agreeing kept checks (plus, with trust_unchecked, those not yet
 * made). */
static inline bool sf_trusted(int32_t checks, uint32_t agreements,
                              const sf_fusion_config_t *cfg) {
    if (cfg->trust_window == 0) return true;
    int32_t agreeing = cfg->trust_unchecked ? cfg->trust_window - checks : 0;
SF_POPCOUNT:
    for (int32_t b = 0; b < 32; ++b) agreeing += (int32_t)((agreements >> b) & 1u);
    return agreeing >= cfg->trust_min_agreements;
}

void spikefuse_fusion_step(sf_fusion_state_t *state, int32_t snn_found, double snn_x,
                           double snn_y, int64_t t_us, const sf_fusion_config_t *cfg,
                           const sf_cnn_result_t cnn[SF_MAX_CNN], int32_t n_cnn,
                           sf_fused_t *out) {
#pragma HLS INTERFACE mode=s_axilite port=state
#pragma HLS INTERFACE mode=s_axilite port=snn_found
#pragma HLS INTERFACE mode=s_axilite port=snn_x
#pragma HLS INTERFACE mode=s_axilite port=snn_y
#pragma HLS INTERFACE mode=s_axilite port=t_us
#pragma HLS INTERFACE mode=s_axilite port=cfg
#pragma HLS INTERFACE mode=s_axilite port=cnn
#pragma HLS INTERFACE mode=s_axilite port=n_cnn
#pragma HLS INTERFACE mode=s_axilite port=out
#pragma HLS INTERFACE mode=s_axilite port=return
    sf_fusion_state_t st = *state;
    const double nan = __builtin_nan("");

    /* 1. CNN results, oldest first (apply_cnn_result). */
SF_CNN:
    for (int32_t i = 0; i < SF_MAX_CNN; ++i) {
        if (i < n_cnn) {
            const sf_cnn_result_t r = cnn[i];
            if (r.found) {
                st.has_anchor = 1;
                st.anchor_x = r.x;
                st.anchor_y = r.y;
                st.anchor_t_us = r.frame_t_us;
                st.anchor_area_px2 = r.has_box ? sf_max0(r.x1 - r.x0) * sf_max0(r.y1 - r.y0) : 0.0;
            } else {
                if (cfg->miss_resets_suspicion) st.suspicion = 0;
                if (cfg->miss_drops_anchor) {
                    st.has_anchor = 0;
                    st.anchor_area_px2 = 0.0;
                }
            }
        }
    }

    /* 2. Anchor age. */
    if (st.has_anchor && cfg->anchor_max_age_us >= 0 &&
        t_us - st.anchor_t_us > cfg->anchor_max_age_us) {
        st.has_anchor = 0;
        st.anchor_area_px2 = 0.0;
    }
    const bool anchor = st.has_anchor != 0;
    double ax = st.anchor_x, ay = st.anchor_y;
    const bool snn = snn_found != 0;

    /* 3. Suspicion. */
    int32_t suspicion = st.suspicion;
    if (!anchor || cfg->suspicion_with_anchor) {
        if (snn && st.has_prev && sf_within(snn_x, snn_y, st.prev_x, st.prev_y,
                                            cfg->snn_radius_px)) {
            suspicion += 1;
            if (cfg->suspicion_max >= 0 && suspicion > cfg->suspicion_max)
                suspicion = cfg->suspicion_max;
        } else {
            suspicion = suspicion - 1 > 0 ? suspicion - 1 : 0;
        }
    }
    const int32_t threshold = cfg->suspicion_threshold;
    const bool request = !anchor && st.suspicion <= threshold && threshold < suspicion;

    /* 4. SNN-trust check (a fresh CNN detection this step), then the output. */
    const bool consistent = anchor && snn &&
                            sf_within(snn_x, snn_y, ax, ay, cfg->anchor_radius_px);
    int32_t checks = st.trust_checks;
    uint32_t agreements = st.trust_agreements;
    if (cfg->trust_window != 0 && anchor && n_cnn > 0 && cnn[n_cnn - 1].found) {
        const uint32_t mask = cfg->trust_window >= 32 ? 0xffffffffu
                                                      : ((1u << cfg->trust_window) - 1u);
        agreements = ((agreements << 1) | (consistent ? 1u : 0u)) & mask;
        checks = checks + 1 < cfg->trust_window ? checks + 1 : cfg->trust_window;
    }
    const bool trusted = sf_trusted(checks, agreements, cfg);
    int64_t anchor_t = st.anchor_t_us;
    bool keep_anchor = anchor;
    out->found = 0;
    out->x = nan;
    out->y = nan;
    out->source = SF_SOURCE_NONE;
    out->snn_trusted = trusted ? 1 : 0;
    if (anchor) {
        if (consistent && trusted) {
            out->found = 1;
            if (cfg->consistent_output_snn) {
                out->x = snn_x;
                out->y = snn_y;
                out->source = SF_SOURCE_SNN;
            } else {
                out->x = ax;
                out->y = ay;
                out->source = SF_SOURCE_ANCHOR;
            }
            if (cfg->anchor_follows_snn) {
                ax = snn_x;
                ay = snn_y;
                anchor_t = t_us;
            }
        } else if (consistent || cfg->inconsistent_output_anchor) {
            out->found = 1;
            out->x = ax;
            out->y = ay;
            out->source = SF_SOURCE_ANCHOR;
        }
    } else if (snn && suspicion > threshold && trusted) {
        out->found = 1;
        out->x = snn_x;
        out->y = snn_y;
        out->source = SF_SOURCE_SNN;
    }
    out->suspicion = suspicion;
    out->request_cnn = request ? 1 : 0;
    out->snn_consistent = consistent ? 1 : 0;

    /* 5. New state. */
    state->suspicion = suspicion;
    state->has_anchor = keep_anchor ? 1 : 0;
    state->anchor_x = keep_anchor ? ax : 0.0;
    state->anchor_y = keep_anchor ? ay : 0.0;
    state->anchor_t_us = anchor_t;
    state->anchor_area_px2 = st.anchor_area_px2;
    state->has_prev = snn ? 1 : 0;
    state->prev_x = snn ? snn_x : 0.0;
    state->prev_y = snn ? snn_y : 0.0;
    state->trust_checks = checks;
    state->trust_agreements = agreements;
}
