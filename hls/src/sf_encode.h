/* sf_encode.h — the velocity and depth encoders (the thermometers' bin indices), for the host
 * (the Zynq's ARM core) that feeds spikefuse_epoch. Bit-identical to
 * spikefuse.snn.config.velocity_bin / depth_bins: the same IEEE double operations in the same
 * order. Not part of the synthesized kernel (it takes the bins).
 */
#ifndef SPIKEFUSE_SF_ENCODE_H
#define SPIKEFUSE_SF_ENCODE_H

#include <math.h>
#include <stdint.h>

#include "sf_params.h"

/* min(K_v, floor(((|v| * epoch_us) / 1e6) / Delta_v)); +-inf -> K_v. v must not be NaN. */
static inline uint32_t sf_velocity_bin(double v_px_s) {
    const double d = fabs(v_px_s) * (double)SF_EPOCH_US / 1e6 / SF_VELOCITY_STEP_PX;
    if (d >= (double)SF_K_V)
        return SF_K_V;
    return (uint32_t)floor(d);
}

/* min(K_d, floor(depth / Delta_d)); 0, negative or non-finite depth is unknown: bin 0. */
static inline uint32_t sf_depth_bin(double depth_m) {
    if (!(isfinite(depth_m) && depth_m > 0.0))
        return 0;
    const double q = floor(depth_m / SF_DEPTH_STEP_M);
    return q >= (double)SF_K_D ? (uint32_t)SF_K_D : (uint32_t)q;
}

#endif /* SPIKEFUSE_SF_ENCODE_H */
