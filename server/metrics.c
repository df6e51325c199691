/* metrics.c - the Prometheus page (metrics.h). */
#define _GNU_SOURCE
#include "server/metrics.h"

#include <stdio.h>
#include <stdlib.h>

#include "server/http.h"
#include "server/server.h"

/* seconds; a 4K frame's render is around a second here */
static const double bound[BT_MET_BUCKETS] = {0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05,
                                             0.1,    0.25,  0.5,    1,     2.5,  10};
static const char *const stage_name[BT_MET_STAGES] = {"dispatch", "render", "merge", "shade",
                                                      "total"};
static const char *const function_name[] = {
    [1] = "read_coils",          [2] = "read_discrete_inputs", [3] = "read_holding_registers",
    [4] = "read_input_registers", [5] = "write_single_coil",   [6] = "write_single_register",
    [15] = "write_multiple_coils", [16] = "write_multiple_registers",
    [23] = "read_write_multiple_registers",
};

void bt_metrics_frame(bt_metrics *m, const double stage_ms[6])
{
    static const int from[BT_MET_STAGES] = {0, 1, 2, 3, 5};
    m->count++;
    for (int k = 0; k < BT_MET_STAGES; k++) {
        double sec = stage_ms[from[k]] / 1000.0;
        m->sum[k] += sec;
        for (int i = 0; i < BT_MET_BUCKETS; i++)
            m->le[k][i] += sec <= bound[i];
    }
}

void bt_metrics_error(bt_metrics *m, uint16_t code)
{
    m->frame_errors[code < BT_MET_CODES ? code : 0]++;
}

static void head(FILE *f, const char *name, const char *type, const char *help)
{
    fprintf(f, "# HELP %s %s\n# TYPE %s %s\n", name, help, name, type);
}

static void histogram(FILE *f, const bt_metrics *m)
{
    const char *n = "btserver_frame_duration_seconds";
    head(f, n, "histogram", "Time of each stage of a rendered frame, from its request (total).");
    for (int k = 0; k < BT_MET_STAGES; k++) {
        for (int i = 0; i < BT_MET_BUCKETS; i++)
            fprintf(f, "%s_bucket{stage=\"%s\",le=\"%g\"} %llu\n", n, stage_name[k], bound[i],
                    (unsigned long long)m->le[k][i]);
        fprintf(f, "%s_bucket{stage=\"%s\",le=\"+Inf\"} %llu\n", n, stage_name[k],
                (unsigned long long)m->count);
        fprintf(f, "%s_sum{stage=\"%s\"} %.6f\n", n, stage_name[k], m->sum[k]);
        fprintf(f, "%s_count{stage=\"%s\"} %llu\n", n, stage_name[k], (unsigned long long)m->count);
    }
}

static void modbus(FILE *f, const bt_mb_counters *mc)
{
    head(f, "btserver_modbus_requests_total", "counter", "Modbus requests by function code.");
    for (int fc = 0; fc < 256; fc++) {
        const char *nm = fc < (int)(sizeof function_name / sizeof *function_name)
                             ? function_name[fc] : NULL;
        if (mc && mc->by_function[fc])
            fprintf(f, "btserver_modbus_requests_total{function=\"%d\",name=\"%s\"} %llu\n", fc,
                    nm ? nm : "other", (unsigned long long)mc->by_function[fc]);
    }
    if (!mc || !mc->requests) /* a series from the start, so rate() has a zero */
        fprintf(f, "btserver_modbus_requests_total{function=\"3\",name=\"%s\"} 0\n", function_name[3]);
    head(f, "btserver_modbus_exceptions_total", "counter", "Modbus exception replies by code.");
    for (int ex = 1; ex < 16; ex++)
        if ((mc && mc->by_exception[ex]) || ex <= 3)
            fprintf(f, "btserver_modbus_exceptions_total{code=\"%d\"} %llu\n", ex,
                    (unsigned long long)(mc ? mc->by_exception[ex] : 0));
}

static void http(FILE *f, const bt_http_counters *hc)
{
    head(f, "btserver_http_requests_total", "counter", "HTTP responses by status code.");
    int any = 0;
    for (int code = 100; hc && code < 600; code++)
        if (hc->by_code[code]) {
            fprintf(f, "btserver_http_requests_total{code=\"%d\"} %llu\n", code,
                    (unsigned long long)hc->by_code[code]);
            any = 1;
        }
    if (!any)
        fprintf(f, "btserver_http_requests_total{code=\"200\"} 0\n");
    head(f, "btserver_http_stream_parts_total", "counter", "Frames encoded for /stream.mjpg.");
    fprintf(f, "btserver_http_stream_parts_total %llu\n",
            (unsigned long long)(hc ? hc->stream_parts : 0));
    head(f, "btserver_http_stream_skipped_total", "counter",
         "Stream parts a slow viewer never sent (a newer one came first).");
    fprintf(f, "btserver_http_stream_skipped_total %llu\n",
            (unsigned long long)(hc ? hc->stream_skipped : 0));
    head(f, "btserver_http_stream_viewers", "gauge", "Open /stream.mjpg responses.");
    fprintf(f, "btserver_http_stream_viewers %d\n", hc ? hc->viewers : 0);
}

char *bt_metrics_page(const struct bt_server *s, size_t *len)
{
    char *buf = NULL;
    size_t n = 0;
    FILE *f = open_memstream(&buf, &n);
    if (!f)
        return NULL;
    const bt_metrics *m = &s->met;
    head(f, "btserver_frames_total", "counter", "Frames rendered (every door).");
    fprintf(f, "btserver_frames_total %llu\n", (unsigned long long)s->c.frames);
    head(f, "btserver_frame_errors_total", "counter", "Frames refused or failed, by error code.");
    for (int code = 1; code < BT_MET_CODES; code++)
        if (m->frame_errors[code] || code == BT_E_INTERNAL)
            fprintf(f, "btserver_frame_errors_total{code=\"%s\"} %llu\n", bt_err_name((uint16_t)code),
                    (unsigned long long)m->frame_errors[code]);
    histogram(f, m);
    head(f, "btserver_clients", "gauge", "Open connections by door.");
    fprintf(f, "btserver_clients{door=\"binary\"} %d\n", s->nclients - s->nrefused - s->nevicted);
    fprintf(f, "btserver_clients{door=\"modbus\"} %d\n", s->mb ? bt_mb_nclients(s->mb) : 0);
    fprintf(f, "btserver_clients{door=\"http\"} %d\n", s->http ? bt_http_counts(s->http)->connections : 0);
    head(f, "btserver_workers", "gauge", "Worker processes configured (--workers).");
    fprintf(f, "btserver_workers %d\n", s->pool.n);
    head(f, "btserver_workers_alive", "gauge", "Worker processes running.");
    fprintf(f, "btserver_workers_alive %d\n", bt_pool_alive(&s->pool));
    head(f, "btserver_worker_restarts_total", "counter", "Workers that died and were replaced.");
    fprintf(f, "btserver_worker_restarts_total %llu\n", (unsigned long long)s->pool.died);
    modbus(f, s->mb ? bt_mb_counts(s->mb) : NULL);
    head(f, "btserver_scene_generation", "gauge", "Generation of the current scene.");
    fprintf(f, "btserver_scene_generation %u\n", s->state.generation);
    http(f, s->http ? bt_http_counts(s->http) : NULL);
    head(f, "btserver_output_bytes", "gauge", "Unsent output of the binary door (--max-output-bytes).");
    fprintf(f, "btserver_output_bytes %llu\n", (unsigned long long)bt_server_output_bytes(s));
    head(f, "btserver_uptime_seconds", "gauge", "Seconds since the server started.");
    fprintf(f, "btserver_uptime_seconds %.3f\n", (bt_now_ms() - s->t_start) / 1000.0);
    if (fclose(f) != 0) {
        free(buf);
        return NULL;
    }
    *len = n;
    return buf;
}
