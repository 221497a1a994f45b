/* loadcell.h - the force side of the simulated sensor: a load profile (CSV or live forces) and the
 * load-cell pair model that turns forces in N into HX711 input, in counts at gain 128.
 *
 *   u_i      = sum_j crosstalk[i][j] * force_j          load the cell bears, N (i, j: 0 tangential, 1 radial)
 *   counts_i = offset_i + gain_i * (u_i + nl_i(u_i) + hy_i(u_i, memory_i))
 *
 * nl: non-linearity, terminal-line definition (zero at no load and at rated load R), quadratic:
 *   nl(u) = 4 * (NL/100) * u * (1 - |u|/R)     max over 0..R = NL % of R, at R/2 (odd in u)
 * hy: hysteresis, a Preisach model of uniform density on 0 <= beta <= alpha <= R applied to x = min(|u|, R)
 *   hy = sign(u) * (0.02*H/R) * (sum_k sign(d_k) d_k^2 - R*x)
 *   d_k: the segments of the cell's reduced load history (its memory: 0, then alternating maxima and
 *   minima still alive after the wiping-out rule, then x). Loading 0 -> R -> 0 gives -/+ (H/100)*R/2 at
 *   R/2, a loading/unloading difference of H % of R; a partial loop 0 -> M -> 0 gives (H/100)*R*(M/R)^2.
 *   The memory is reset when the load changes sign or returns to zero, and is fed with the load at
 *   every conversion of the cell's chip. No hysteresis beyond R (the loop closes at rated load).
 * plus Gaussian input noise (HX711 datasheet: 90 nV rms input-referred at 80 SPS, gain 128), scaled
 * by the PGA gain the conversion uses, and clipped to the 24-bit range as the chip saturates.
 * Called by hx711.c at every conversion. */
#ifndef SIMUNO_LOADCELL_H
#define SIMUNO_LOADCELL_H
#include <stdint.h>
#include "prng.h"

#define HX711_CODE_MAX  8388607     /* 0x7FFFFF: input >= +0.5*AVDD/gain */
#define HX711_CODE_MIN (-8388608)   /* 0x800000: input <= -0.5*AVDD/gain */

typedef struct loadcell_model {
	double gain_counts_per_n[2];  /* at PGA gain 128 */
	double offset_counts[2];      /* at PGA gain 128 (bridge imbalance + ADC offset) */
	double crosstalk[2][2];       /* [i][j]: share of force j seen by cell i; diagonal 1 */
	double noise_nv_rms;          /* input-referred noise, nV rms */
	double avdd_v;                /* HX711 analog supply (full scale is +-0.5*AVDD/gain) */
	double rated_force_n[2];      /* rated capacity R of each cell, N */
	double nonlinearity_pct_fs[2];/* NL: terminal-line non-linearity, % of rated output (signed) */
	double hysteresis_pct_fs[2];  /* H: max loading/unloading difference over 0..R..0, % of rated output */
} loadcell_model_t;

#define LOADCELL_MEMORY_MAX 64    /* turning points kept; beyond, the newest inner loop is forgotten */

/* The hysteresis memory of one cell (its reduced load history, |load| in N). */
typedef struct loadcell_memory {
	int sign;                     /* sign of the load the memory belongs to (-1, 0, +1) */
	int n;                        /* points in x[]: x[0] = 0, turning points, then the current load */
	double x[LOADCELL_MEMORY_MAX];
} loadcell_memory_t;

typedef struct profile_point {
	double t_s, force_n[2];
} profile_point_t;

typedef struct force_source {
	profile_point_t *points;      /* CSV profile, sorted by time; NULL when none */
	int n_points;
	int use_profile;              /* 0 once a live force has been set */
	double live_force_n[2];
	double t0_s;                  /* the profile's time origin, simulated s (--profile-from-open moves it) */
} force_source_t;

/* Fill m with the documented defaults (see docs/simulator.md). */
void loadcell_defaults(loadcell_model_t *m);
/* Load a CSV profile "t_s,tangential_n,radial_n" (header line required). On error returns -1 and
 * writes a message naming the file and line into err. */
int force_load_profile(force_source_t *f, const char *path, char *err, int errlen);
/* Force on both axes at time t_s: profile at t_s - t0_s (linear interpolation, held outside its span)
 * or live. */
void force_at(const force_source_t *f, double t_s, double force_n[2]);
/* Volts per count at a PGA gain: 0.5*AVDD/gain/2^23. */
double loadcell_volts_per_count(const loadcell_model_t *m, int pga_gain);
/* Empty memory (no load history). */
void loadcell_memory_reset(loadcell_memory_t *h);
/* Non-linearity deviation nl(u) of cell `chip`, N. */
double loadcell_nonlinearity_n(const loadcell_model_t *m, int chip, double u);
/* Feed load u (N) into the cell's memory; returns the hysteresis deviation hy, N. */
double loadcell_hysteresis_n(const loadcell_model_t *m, int chip, loadcell_memory_t *h, double u);
/* The cell's output in N-equivalent, u + nl + hy, for these forces (updates the memory). */
double loadcell_output_n(const loadcell_model_t *m, int chip, const double force_n[2], loadcell_memory_t *h);
/* One conversion of cell `chip` (channel A) at PGA gain `pga_gain`: counts incl. noise, clipped.
 * Feeds the memory. */
int32_t loadcell_convert(const loadcell_model_t *m, int chip, const double force_n[2], int pga_gain,
		loadcell_memory_t *h, prng_t *rng);
/* Channel B (gain 32): nothing is wired to it, so noise only (clipped). */
int32_t loadcell_convert_unwired(const loadcell_model_t *m, int pga_gain, prng_t *rng);

#endif
