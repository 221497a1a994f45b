/* loadcell.c - load profile and load-cell pair model (see loadcell.h). */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "loadcell.h"

/* Defaults: a pair of 1.0 mV/V load cells rated 50 kg (490.3 N) each, excited at AVDD = 5 V:
 * 5.0 mV at rated load = 10.20 uV/N; one count at gain 128 is 0.5*5/128/2^23 = 2.328 nV, so
 * 10.20e-6 / 2.328e-9 = 4381 counts/N. Two cells are never identical: 4381 and 4297 (2 % apart).
 * Offsets: bridge imbalance of a few 10^4 counts (~0.1 mV). Cross-talk 1.5 % and -1.2 %.
 * Rated capacity 490.3 N (50 kg) each; non-linearity and hysteresis 0.05 % of rated output each:
 * typical datasheet class values of small aluminium single-point / bending-beam cells (e.g. the
 * "0.05 % FS" class of 1-2 mV/V cells); the paper's GML-692 datasheet was not available.
 * These match alfs.sim.sensor.LoadCellModel's defaults (which always passes them explicitly). */
void loadcell_defaults(loadcell_model_t *m)
{
	m->gain_counts_per_n[0] = 4381.0;
	m->gain_counts_per_n[1] = 4297.0;
	m->offset_counts[0] = 31250.0;
	m->offset_counts[1] = -18400.0;
	m->crosstalk[0][0] = 1.0;
	m->crosstalk[0][1] = 0.015;
	m->crosstalk[1][0] = -0.012;
	m->crosstalk[1][1] = 1.0;
	m->noise_nv_rms = 90.0;
	m->avdd_v = 5.0;
	for (int i = 0; i < 2; i++) {
		m->rated_force_n[i] = 490.3;
		m->nonlinearity_pct_fs[i] = 0.05;
		m->hysteresis_pct_fs[i] = 0.05;
	}
}

static int cmp_points(const void *a, const void *b)
{
	double ta = ((const profile_point_t *)a)->t_s, tb = ((const profile_point_t *)b)->t_s;
	return (ta > tb) - (ta < tb);
}

int force_load_profile(force_source_t *f, const char *path, char *err, int errlen)
{
	FILE *fp = fopen(path, "r");
	if (!fp) {
		snprintf(err, errlen, "profile %s: cannot open: %s", path, strerror(errno));
		return -1;
	}
	char line[512];
	int lineno = 0, cap = 0, n = 0;
	profile_point_t *pts = NULL;
	while (fgets(line, sizeof(line), fp)) {
		lineno++;
		if (lineno == 1) {
			/* a UTF-8 byte-order mark, as spreadsheets write ("CSV UTF-8"), is not part of the header */
			const char *head = strncmp(line, "\xEF\xBB\xBF", 3) == 0 ? line + 3 : line;
			if (strncmp(head, "t_s,tangential_n,radial_n", 25) != 0) {
				snprintf(err, errlen, "profile %s line 1: expected header "
						"'t_s,tangential_n,radial_n'", path);
				goto fail;
			}
			continue;
		}
		if (line[0] == '\n' || line[0] == '\r' || line[0] == '\0')
			continue;
		double t, ft, fr;
		char extra;
		if (sscanf(line, "%lf,%lf,%lf %c", &t, &ft, &fr, &extra) != 3 ||
				!isfinite(t) || !isfinite(ft) || !isfinite(fr)) {
			snprintf(err, errlen, "profile %s line %d: expected three numbers "
					"t_s,tangential_n,radial_n", path, lineno);
			goto fail;
		}
		if (n == cap) {
			cap = cap ? 2 * cap : 256;
			profile_point_t *np = realloc(pts, cap * sizeof(*pts));
			if (!np) {
				snprintf(err, errlen, "profile %s: out of memory", path);
				goto fail;
			}
			pts = np;
		}
		pts[n].t_s = t;
		pts[n].force_n[0] = ft;
		pts[n].force_n[1] = fr;
		n++;
	}
	fclose(fp);
	if (n == 0) {
		snprintf(err, errlen, "profile %s: no data rows", path);
		free(pts);
		return -1;
	}
	qsort(pts, n, sizeof(*pts), cmp_points);
	f->points = pts;
	f->n_points = n;
	f->use_profile = 1;
	return 0;
fail:
	fclose(fp);
	free(pts);
	return -1;
}

void force_at(const force_source_t *f, double t_s, double force_n[2])
{
	if (!f->use_profile || !f->points) {
		force_n[0] = f->live_force_n[0];
		force_n[1] = f->live_force_n[1];
		return;
	}
	const profile_point_t *p = f->points;
	int n = f->n_points;
	t_s -= f->t0_s;
	if (t_s <= p[0].t_s) {
		force_n[0] = p[0].force_n[0];
		force_n[1] = p[0].force_n[1];
		return;
	}
	if (t_s >= p[n - 1].t_s) {
		force_n[0] = p[n - 1].force_n[0];
		force_n[1] = p[n - 1].force_n[1];
		return;
	}
	int lo = 0, hi = n - 1;     /* p[lo].t <= t < p[hi].t */
	while (hi - lo > 1) {
		int mid = (lo + hi) / 2;
		if (p[mid].t_s <= t_s)
			lo = mid;
		else
			hi = mid;
	}
	double span = p[hi].t_s - p[lo].t_s;
	double w = span > 0 ? (t_s - p[lo].t_s) / span : 0.0;
	for (int j = 0; j < 2; j++)
		force_n[j] = p[lo].force_n[j] + w * (p[hi].force_n[j] - p[lo].force_n[j]);
}

double loadcell_volts_per_count(const loadcell_model_t *m, int pga_gain)
{
	return 0.5 * m->avdd_v / pga_gain / 8388608.0;
}

static int32_t clip24(double counts)
{
	if (counts >= HX711_CODE_MAX)
		return HX711_CODE_MAX;
	if (counts <= HX711_CODE_MIN)
		return HX711_CODE_MIN;
	return (int32_t)lrint(counts);
}

static double noise_counts(const loadcell_model_t *m, int pga_gain, prng_t *rng)
{
	/* input-referred noise in V over the size of one count at this gain */
	double sd = m->noise_nv_rms * 1e-9 / loadcell_volts_per_count(m, pga_gain);
	return sd * prng_normal(rng);
}

void loadcell_memory_reset(loadcell_memory_t *h)
{
	h->sign = 0;
	h->n = 1;
	h->x[0] = 0.0;
}

double loadcell_nonlinearity_n(const loadcell_model_t *m, int chip, double u)
{
	double k = 0.04 * m->nonlinearity_pct_fs[chip];
	return k * u * (1.0 - fabs(u) / m->rated_force_n[chip]);
}

/* Madelung's rules on the reduced history x[0] = 0, x[1] (max), x[2] (min), ..., x[n-1] (current). */
static void memory_feed(loadcell_memory_t *h, double x)
{
	double *L = h->x;
	if (h->n == 1) {
		if (x > 0.0) {
			L[1] = x;
			h->n = 2;
		}
		return;
	}
	double last = L[h->n - 1], prev = L[h->n - 2];
	int rising = last > prev;
	if ((rising && x >= last) || (!rising && x <= last)) {
		L[h->n - 1] = x;            /* same direction: the current point moves */
	} else {
		if (h->n == LOADCELL_MEMORY_MAX) {
			/* full: forget the newest inner loop (its two points before the current one) */
			L[h->n - 3] = L[h->n - 1];
			h->n -= 2;
		}
		L[h->n++] = x;              /* reversal: the current point becomes a turning point */
	}
	while (h->n >= 3) {             /* wiping out: a loop closed by the current point is forgotten */
		double a = L[h->n - 3], b = L[h->n - 2], c = L[h->n - 1];
		if ((c > b && c >= a) || (c < b && c <= a)) {
			L[h->n - 3] = c;
			h->n -= 2;
		} else {
			break;
		}
	}
}

double loadcell_hysteresis_n(const loadcell_model_t *m, int chip, loadcell_memory_t *h, double u)
{
	double hy = m->hysteresis_pct_fs[chip];
	if (hy == 0.0)
		return 0.0;
	double r = m->rated_force_n[chip];
	int sign = (u > 0.0) - (u < 0.0);
	if (sign != h->sign) {
		loadcell_memory_reset(h);
		h->sign = sign;
	}
	double x = fabs(u);
	if (x > r)
		x = r;
	memory_feed(h, x);
	double s = 0.0;
	for (int k = 1; k < h->n; k++) {
		double d = h->x[k] - h->x[k - 1];
		s += d > 0.0 ? d * d : -(d * d);
	}
	return sign * (0.02 * hy / r) * (s - r * x);
}

double loadcell_output_n(const loadcell_model_t *m, int chip, const double force_n[2], loadcell_memory_t *h)
{
	double u = m->crosstalk[chip][0] * force_n[0] + m->crosstalk[chip][1] * force_n[1];
	double nl = loadcell_nonlinearity_n(m, chip, u);
	double hy = loadcell_hysteresis_n(m, chip, h, u);
	return u + nl + hy;
}

int32_t loadcell_convert(const loadcell_model_t *m, int chip, const double force_n[2], int pga_gain,
		loadcell_memory_t *h, prng_t *rng)
{
	double c128 = m->offset_counts[chip] + m->gain_counts_per_n[chip] * loadcell_output_n(m, chip, force_n, h);
	/* the bridge voltage is fixed; counts scale with the PGA gain */
	double counts = c128 * (pga_gain / 128.0) + noise_counts(m, pga_gain, rng);
	return clip24(counts);
}

int32_t loadcell_convert_unwired(const loadcell_model_t *m, int pga_gain, prng_t *rng)
{
	return clip24(noise_counts(m, pga_gain, rng));
}
