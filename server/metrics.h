/* metrics.h - the server's figures for Prometheus (GET /metrics): what the
 * loop counts for them (frame stage times, failed frames by code) and the
 * page, text exposition format 0.0.4.
 *
 * Names: btserver_frames_total, btserver_frame_errors_total{code},
 * btserver_frame_duration_seconds{stage} (a histogram: dispatch, render,
 * merge, shade, total), btserver_clients{door}, btserver_workers,
 * btserver_workers_alive, btserver_worker_restarts_total,
 * btserver_modbus_requests_total{function},
 * btserver_modbus_exceptions_total{code}, btserver_scene_generation,
 * btserver_http_requests_total{code}, btserver_output_bytes,
 * btserver_uptime_seconds.  Counters start at 0 with the process.
 */
#ifndef BT_SRV_METRICS_H
#define BT_SRV_METRICS_H

#include <stddef.h>
#include <stdint.h>

#define BT_MET_STAGES 5         /* dispatch, render, merge, shade, total */
#define BT_MET_BUCKETS 13       /* upper bounds in metrics.c, +Inf besides */
#define BT_MET_CODES 32         /* bt_errcode values counted apart */

typedef struct bt_metrics {
    uint64_t count;                                 /* frames observed */
    double sum[BT_MET_STAGES];                      /* seconds */
    uint64_t le[BT_MET_STAGES][BT_MET_BUCKETS];     /* frames with a stage at most bound[i] */
    uint64_t frame_errors[BT_MET_CODES];            /* failed frames by bt_errcode */
} bt_metrics;

/* A frame done: stage_ms as the loop keeps them (dispatch, render, merge,
 * shade, send, total; send is not known yet and not observed). */
void bt_metrics_frame(bt_metrics *m, const double stage_ms[6]);
/* A frame refused or failed with bt_errcode code. */
void bt_metrics_error(bt_metrics *m, uint16_t code);

struct bt_server;
/* The page, malloc'd and NUL-terminated (*len bytes); NULL when out of memory. */
char *bt_metrics_page(const struct bt_server *s, size_t *len);

#endif
