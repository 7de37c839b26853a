/* spikefuse_filter.cpp — one epoch of the ego-motion filter (docs/design.md, "The ego-motion filter (exact semantics)"), for
 * Vitis HLS and for g++ C-simulation.
 *
 * Memory layout (sizes in sf_params.h; see hls/README.md):
 *   eh[b][y * SF_EH_BANK_WORDS + w / SF_EH_BANKS][lane]   2H potential of pixel
 *        (y, x = w * SF_LANES + lane), word w of the row in bank b = w % SF_EH_BANKS;
 *   ev[b][(y / SF_EV_BANKS) * SF_WORDS + w][lane]         2V potential, row y in bank
 *        b = y % SF_EV_BANKS;
 *   bmap[y * SF_WORDS + w]                                layer-1 bits (SF_BINARIZE), a lane each;
 *   colpix[lane][w]                                       layer-3 spikes per column.
 * A word (SF_LANES potentials) is one memory access: ARRAY_RESHAPE packs the lanes, and
 * ARRAY_PARTITION makes each bank its own memory. An event's SF_SPAN 2H potentials lie in at most
 * SF_EH_TOUCH consecutive words of one row (distinct banks), its SF_SPAN 2V potentials in
 * SF_SPAN consecutive rows (distinct banks): each bank sees one read-modify-write per event. The
 * epoch scan reads (and clears) one word of each array per cycle.
 *
 * Loop labels and their PIPELINE II are read by eval/hls_estimate.py.
 */
#include "spikefuse.h"

static inline sf_pot_t sf_sat_add(sf_pot_t a, uint32_t w) {
    const uint32_t s = (uint32_t)a + w; /* a <= SF_POT_MAX < 2^30, w < 2^30: no overflow */
    return (sf_pot_t)(s > (uint32_t)SF_POT_MAX ? (uint32_t)SF_POT_MAX : s);
}

#if SF_LANES <= 8
typedef uint8_t sf_mask_t;
#elif SF_LANES <= 16
typedef uint16_t sf_mask_t;
#else
typedef uint32_t sf_mask_t;
#endif

void spikefuse_epoch(const sf_event_t events[SF_MAX_EVENTS], uint32_t n_events, uint32_t kv_h,
                     uint32_t kv_v, uint32_t has_depth, const uint8_t depth_bin[SF_PADDED_PIXELS],
                     sf_result_t *result, uint32_t row_hist[SF_N_ROW_BINS],
                     uint32_t col_hist[SF_N_COL_BINS], uint8_t maps[SF_PADDED_PIXELS]) {
#pragma HLS INTERFACE mode=m_axi port=events offset=slave bundle=gmem0 depth=SF_MAX_EVENTS
#pragma HLS INTERFACE mode=m_axi port=depth_bin offset=slave bundle=gmem1 depth=SF_PADDED_PIXELS
#pragma HLS INTERFACE mode=m_axi port=maps offset=slave bundle=gmem2 depth=SF_PADDED_PIXELS
#pragma HLS INTERFACE mode=m_axi port=row_hist offset=slave bundle=gmem3 depth=SF_N_ROW_BINS
#pragma HLS INTERFACE mode=m_axi port=col_hist offset=slave bundle=gmem3 depth=SF_N_COL_BINS
#pragma HLS INTERFACE mode=s_axilite port=result
#pragma HLS INTERFACE mode=s_axilite port=n_events
#pragma HLS INTERFACE mode=s_axilite port=kv_h
#pragma HLS INTERFACE mode=s_axilite port=kv_v
#pragma HLS INTERFACE mode=s_axilite port=has_depth
#pragma HLS INTERFACE mode=s_axilite port=return

    static sf_pot_t eh[SF_EH_BANKS][SF_HEIGHT * SF_EH_BANK_WORDS][SF_LANES];
#pragma HLS ARRAY_PARTITION variable=eh complete dim=1
#pragma HLS ARRAY_RESHAPE variable=eh complete dim=3
    static sf_pot_t ev[SF_EV_BANKS][SF_EV_BANK_ROWS * SF_WORDS][SF_LANES];
#pragma HLS ARRAY_PARTITION variable=ev complete dim=1
#pragma HLS ARRAY_RESHAPE variable=ev complete dim=3
    static sf_mask_t bmap[SF_HEIGHT * SF_WORDS];
    static uint16_t colpix[SF_LANES][SF_WORDS];
#pragma HLS ARRAY_PARTITION variable=colpix complete dim=1
#pragma HLS ARRAY_PARTITION variable=SF_W_H complete
#pragma HLS ARRAY_PARTITION variable=SF_W_V complete
#pragma HLS ARRAY_PARTITION variable=SF_D_Q complete

    /* ---- layer 1: per event, add the span weights to the 2*SF_SPAN potentials ---- */
SF_EVENTS:
    for (uint32_t i = 0; i < n_events; ++i) {
#pragma HLS PIPELINE II=2
#pragma HLS LOOP_TRIPCOUNT min=0 max=SF_MAX_EVENTS
        const sf_event_t e = events[i];
        const bool keep = SF_POLARITY == 0 || (SF_POLARITY == 1 && e.p == 1) ||
                          (SF_POLARITY == 2 && e.p == 0);
        const uint32_t x = e.x, y = e.y;
        const uint32_t xw = x / SF_LANES, lane = x % SF_LANES;
        bool add = keep;
        if (SF_BINARIZE && keep) { /* only the first event at a pixel counts */
            const sf_mask_t bit = (sf_mask_t)((sf_mask_t)1 << lane);
            const sf_mask_t m = bmap[y * SF_WORDS + xw];
            add = (m & bit) == 0;
            bmap[y * SF_WORDS + xw] = (sf_mask_t)(m | bit);
        }
        if (add) {
            /* 2H: E_h[y, x + k] += w_h[k], k = 0 .. s-1, inside the row. Bank b holds the one
             * touched word w = xw + j with w % SF_EH_BANKS == b. */
        SF_EH_UPDATE:
            for (uint32_t b = 0; b < SF_EH_BANKS; ++b) {
#pragma HLS UNROLL
                const uint32_t j = (b + SF_EH_BANKS - xw % SF_EH_BANKS) % SF_EH_BANKS;
                const uint32_t w = xw + j;
                if (j < SF_EH_TOUCH && w < SF_WORDS) {
                    const uint32_t idx = y * SF_EH_BANK_WORDS + w / SF_EH_BANKS;
                    for (uint32_t l = 0; l < SF_LANES; ++l) {
#pragma HLS UNROLL
                        const uint32_t col = w * SF_LANES + l;
                        if (col >= x && col - x < SF_SPAN && col < SF_WIDTH)
                            eh[b][idx][l] = sf_sat_add(eh[b][idx][l], SF_W_H[col - x]);
                    }
                }
            }
            /* 2V: E_v[y - k, x] += w_v[k], k = 0 .. s-1, inside the sensor. Bank b holds the
             * one touched row y - k with (y - k) % SF_EV_BANKS == b. */
        SF_EV_UPDATE:
            for (uint32_t b = 0; b < SF_EV_BANKS; ++b) {
#pragma HLS UNROLL
                const uint32_t k = (y % SF_EV_BANKS + SF_EV_BANKS - b) % SF_EV_BANKS;
                if (k < SF_SPAN && k <= y) {
                    const uint32_t idx = ((y - k) / SF_EV_BANKS) * SF_WORDS + xw;
                    ev[b][idx][lane] = sf_sat_add(ev[b][idx][lane], SF_W_V[k]);
                }
            }
        }
    }

    /* ---- layers 2-4: SF_LANES pixels per cycle; clear the state behind the scan ---- */
    const int32_t i_vh = SF_V_Q[kv_h];
    const int32_t i_vv = SF_V_Q[kv_v];
    uint32_t y = 0, xw = 0;
    uint32_t row_acc = 0, rbin_acc = 0, rbin = 0, rbin_fill = 0, best_r = 0, best_rbin = 0;
    uint32_t n_s3 = 0;
SF_SCAN:
    for (uint32_t i = 0; i < (uint32_t)SF_HEIGHT * SF_WORDS; ++i) {
#pragma HLS PIPELINE II=1
/* colpix[l][xw] is revisited SF_WORDS iterations later (next row): no hazard within the
 * pipeline depth as long as SF_WORDS exceeds it (80 words at 640 px, 8 lanes). */
#pragma HLS DEPENDENCE variable=colpix type=inter false
        const uint32_t eb = xw % SF_EH_BANKS;
        const uint32_t ei = y * SF_EH_BANK_WORDS + xw / SF_EH_BANKS;
        const uint32_t vb = y % SF_EV_BANKS;
        const uint32_t vi = (y / SF_EV_BANKS) * SF_WORDS + xw;
        uint32_t word_s3 = 0;
    SF_LANES_LOOP:
        for (uint32_t l = 0; l < SF_LANES; ++l) {
#pragma HLS UNROLL
            const uint32_t x = xw * SF_LANES + l;
            const uint32_t p = i * SF_LANES + l;
            const int32_t e_h = (int32_t)eh[eb][ei][l];
            const int32_t e_v = (int32_t)ev[vb][vi][l];
            eh[eb][ei][l] = 0;
            ev[vb][vi][l] = 0;
            const int32_t i_d = has_depth ? SF_D_Q[depth_bin[p]] : 0;
            const bool inside = x < SF_WIDTH;
            const bool s_h = inside && (e_h - i_vh - i_d > SF_THETA_Q);
            const bool s_v = inside && (e_v - i_vv - i_d > SF_THETA_Q);
            const bool s_3 = s_h && s_v;
            colpix[l][xw] = (uint16_t)(colpix[l][xw] + (s_3 ? 1 : 0));
            word_s3 += s_3 ? 1u : 0u;
            maps[p] = (uint8_t)((s_h ? 1 : 0) | (s_v ? 2 : 0) | (s_3 ? 4 : 0));
        }
        if (SF_BINARIZE)
            bmap[i] = 0;
        row_acc += word_s3;
        if (xw == SF_WORDS - 1) { /* end of row y: row histogram, binned, and its maximum */
            rbin_acc += row_acc;
            n_s3 += row_acc;
            row_acc = 0;
            if (rbin_fill == SF_HIST_BIN - 1 || y == SF_HEIGHT - 1) {
                row_hist[rbin] = rbin_acc;
                if (rbin == 0 || rbin_acc > best_r) { /* lowest index on ties */
                    best_r = rbin_acc;
                    best_rbin = rbin;
                }
                rbin_acc = 0;
                rbin_fill = 0;
                ++rbin;
            } else {
                ++rbin_fill;
            }
            xw = 0;
            ++y;
        } else {
            ++xw;
        }
    }

    /* ---- column histogram, binned, and its maximum; clear the column counters ---- */
    uint32_t cbin_acc = 0, cbin = 0, cbin_fill = 0, best_c = 0, best_cbin = 0;
SF_COLS:
    for (uint32_t x = 0; x < SF_WIDTH; ++x) {
#pragma HLS PIPELINE II=1
        const uint32_t l = x % SF_LANES, w = x / SF_LANES;
        cbin_acc += colpix[l][w];
        colpix[l][w] = 0;
        if (cbin_fill == SF_HIST_BIN - 1 || x == SF_WIDTH - 1) {
            col_hist[cbin] = cbin_acc;
            if (cbin == 0 || cbin_acc > best_c) {
                best_c = cbin_acc;
                best_cbin = cbin;
            }
            cbin_acc = 0;
            cbin_fill = 0;
            ++cbin;
        } else {
            ++cbin_fill;
        }
    }

    const uint32_t c_first = best_cbin * SF_HIST_BIN, r_first = best_rbin * SF_HIST_BIN;
    const uint32_t c_last = (c_first + SF_HIST_BIN < SF_WIDTH ? c_first + SF_HIST_BIN
                                                              : SF_WIDTH) - 1;
    const uint32_t r_last = (r_first + SF_HIST_BIN < SF_HEIGHT ? r_first + SF_HIST_BIN
                                                               : SF_HEIGHT) - 1;
    result->found = n_s3 >= SF_MIN_ACTIVITY ? 1u : 0u;
    result->n_s3 = n_s3;
    result->x2 = c_first + c_last;
    result->y2 = r_first + r_last;
}
