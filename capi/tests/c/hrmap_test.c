/* The C ABI against a real hrmap-server (tests/c_api.rs builds and runs this):
 *   hrmap_test URL MAP THREADS_MAP OUT_DIR COMPACT_MAP
 * every error path first, then uploads, a flush, the priors at a pose written to OUT_DIR for
 * the Rust side to compare, 8 threads sharing one client (on THREADS_MAP), and the options of
 * hrmap_connect_with: compact uploads (on COMPACT_MAP), read-only, lazy, bad options. Exits 0 when every check held;
 * prints the first failed check otherwise. */
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"


static const char *MAP, *THREADS_MAP;
static hrmap_client *CLIENT;

/* One frame's raster: a divider along the heading 1.8 m left of the ego, a boundary 6 m right. */
static void frame_raster(uint8_t *raster) {
    memset(raster, 0, HRMAP_RASTER_LEN);
    for (int r = 0; r < 200; r++) {
        raster[0 * 20000 + r * 100 + 44] = 1; /* ego y = 15 - 44.5 * 0.3 = 1.65 m */
        raster[2 * 20000 + r * 100 + 70] = 1; /* ego y = -6.15 m */
    }
}

static int write_file(const char *dir, const char *name, const void *data, size_t len) {
    char path[4096];
    snprintf(path, sizeof path, "%s/%s", dir, name);
    FILE *f = fopen(path, "wb");
    if (!f) return 0;
    size_t n = fwrite(data, 1, len, f);
    fclose(f);
    return n == len;
}

struct priors {
    float local_map[HRMAP_LOCAL_MAP_LEN];
    int64_t prior_pos[HRMAP_PRIOR_CELLS];
    float prior_label[HRMAP_PRIOR_CELLS * 3];
    uint8_t prior_mask[HRMAP_PRIOR_CELLS];
};

static void *worker(void *arg) {
    int id = (int)(intptr_t)arg;
    struct priors *p = malloc(sizeof *p);
    uint8_t *raster = malloc(HRMAP_RASTER_LEN);
    frame_raster(raster);
    for (int k = 0; k < 20; k++) {
        int rc = hrmap_local_map(CLIENT, THREADS_MAP, 100.0 + k, 50.0, 0.0, p->local_map, p->prior_pos,
                                 p->prior_label, p->prior_mask);
        CHECK(rc == HRMAP_OK || rc == HRMAP_STALE, "thread %d call %d: %d", id, k, rc);
        if (k % 4 == 0) {
            char upload_id[64];
            snprintf(upload_id, sizeof upload_id, "thread-%d-%d", id, k);
            rc = hrmap_upload_raster(CLIENT, THREADS_MAP, "c-threads", upload_id, 1000 + k, 100.0 + k, 50.0,
                                     0.0, raster);
            CHECK(rc == HRMAP_OK, "thread %d upload %d: %d", id, k, rc);
        }
    }
    free(raster);
    free(p);
    return NULL;
}

/* hrmap_connect_with: bad options refused, a compact client fusing a 120 m drive into a few
 * uploads, a read-only client queueing nothing, a lazy client made while no server answers. */
static void options_checks(const char *url, const char *compact_map) {
    hrmap_options o;
    hrmap_client *c = NULL;
    CHECK(hrmap_options_init(NULL) == HRMAP_ERR_NULL, "NULL options");
    CHECK(hrmap_options_init(&o) == HRMAP_OK, "init");
    CHECK(o.upload_strategy == HRMAP_UPLOAD_EVERY_FRAME && o.refresh_timeout_ms == 50 &&
              o.compact_every_m == 200.0 && o.lazy == 0 && o.token == NULL,
          "defaults");
    o.upload_strategy = 7;
    CHECK(hrmap_connect_with(url, &o, &c) == HRMAP_ERR_INVALID_ARGUMENT && c == NULL, "strategy 7");
    CHECK(strstr(hrmap_last_error(), "upload_strategy") != NULL, "names the field");
    hrmap_options_init(&o);
    o.upload_strategy = HRMAP_UPLOAD_COMPACT_VOTE;
    o.compact_every_m = 0.5;
    CHECK(hrmap_connect_with(url, &o, &c) == HRMAP_ERR_INVALID_ARGUMENT, "every 0.5 m");
    hrmap_options_init(&o);
    o.client_cert_pem = "-----BEGIN CERTIFICATE-----";
    CHECK(hrmap_connect_with(url, &o, &c) == HRMAP_ERR_INVALID_ARGUMENT, "a cert without key");
    hrmap_options_init(&o);
    o.refresh_timeout_ms = 0;
    CHECK(hrmap_connect_with(url, &o, &c) == HRMAP_ERR_INVALID_ARGUMENT, "a 0 ms deadline");
    CHECK(hrmap_connect_with(url, NULL, NULL) == HRMAP_ERR_NULL, "NULL out");

    uint8_t *raster = malloc(HRMAP_RASTER_LEN);
    struct priors *p = calloc(1, sizeof *p);
    frame_raster(raster);
    hrmap_stats stats;

    /* Compact, fused by vote, every 20 m: 120 frames a metre apart become a few uploads. */
    hrmap_options_init(&o);
    o.upload_strategy = HRMAP_UPLOAD_COMPACT_VOTE;
    o.compact_every_m = 20.0;
    o.refresh_timeout_ms = 10000;
    CHECK(hrmap_connect_with(url, &o, &c) == HRMAP_OK, "compact client");
    for (int k = 0; k < 120; k++) {
        int rc = hrmap_upload_raster(c, compact_map, "c-compact", "unused", 1000000LL * k,
                                     300.0 + k, 50.0, 0.0, raster);
        CHECK(rc == HRMAP_OK, "compact frame %d: %d", k, rc);
    }
    CHECK(hrmap_flush(c, 20000) == HRMAP_OK, "compact flush");
    CHECK(hrmap_upload_stats(c, &stats) == HRMAP_OK, "stats");
    /* A slow attempt retried counts as a duplicate (applied once); none is refused or lost. */
    CHECK(stats.accepted >= 5 && stats.accepted <= 12 &&
              stats.applied + stats.duplicates == stats.accepted && stats.rejected == 0 &&
              stats.pending == 0,
          "compact: %llu applied, %llu duplicates, %llu rejected of %llu accepted",
          (unsigned long long)stats.applied, (unsigned long long)stats.duplicates,
          (unsigned long long)stats.rejected, (unsigned long long)stats.accepted);
    CHECK(hrmap_local_map(c, compact_map, 360.0, 50.0, 0.0, p->local_map, p->prior_pos,
                          p->prior_label, p->prior_mask) == HRMAP_OK, "compact priors");
    double ones = 0;
    for (int i = 0; i < HRMAP_LOCAL_MAP_LEN; i++) ones += p->local_map[i];
    CHECK(ones > 100, "the compact drive is in the map: %f", ones);
    hrmap_client_free(c);

    /* Read-only: nothing queued. */
    hrmap_options_init(&o);
    o.upload_strategy = HRMAP_UPLOAD_READ_ONLY;
    CHECK(hrmap_connect_with(url, &o, &c) == HRMAP_OK, "read-only client");
    CHECK(hrmap_upload_raster(c, compact_map, "c-ro", "ro-1", 1, 0, 0, 0, raster) == HRMAP_OK, "ro");
    raster[5] = 3;
    CHECK(hrmap_upload_raster(c, compact_map, "c-ro", "ro-2", 1, 0, 0, 0, raster) ==
              HRMAP_ERR_INVALID_ARGUMENT, "read-only still checks the raster");
    raster[5] = 0;
    CHECK(hrmap_flush(c, 1000) == HRMAP_OK, "ro flush");
    CHECK(hrmap_upload_stats(c, &stats) == HRMAP_OK && stats.accepted == 0, "nothing queued");
    hrmap_client_free(c);

    /* Lazy, with no server: made at once; reads fail with HRMAP_ERR_CONNECT, uploads queue. */
    hrmap_options_init(&o);
    o.lazy = 1;
    CHECK(hrmap_connect_with("http://127.0.0.1:1", &o, &c) == HRMAP_OK, "lazy client");
    int rc = hrmap_local_map(c, compact_map, 0, 0, 0, p->local_map, p->prior_pos, p->prior_label,
                             p->prior_mask);
    CHECK(rc == HRMAP_ERR_CONNECT, "lazy read without a server: %d", rc);
    CHECK(hrmap_upload_raster(c, compact_map, "c-lazy", "lazy-1", 1, 0, 0, 0, raster) == HRMAP_OK,
          "lazy upload queued");
    CHECK(hrmap_flush(c, 200) == HRMAP_ERR_TIMEOUT, "nothing acknowledged without a server");
    hrmap_client_free(c);

    free(p);
    free(raster);
}

int main(int argc, char **argv) {
    CHECK(argc == 6, "usage: hrmap_test URL MAP THREADS_MAP OUT_DIR COMPACT_MAP");
    const char *url = argv[1], *out_dir = argv[4];
    MAP = argv[2];
    THREADS_MAP = argv[3];
    CHECK(hrmap_abi_version() == HRMAP_ABI_VERSION, "abi %d", hrmap_abi_version());
    CHECK(strlen(hrmap_version()) > 0, "version");

    /* Connecting: NULL where not allowed, a bad URL, an unreachable server. */
    hrmap_client *c = (hrmap_client *)1;
    CHECK(hrmap_connect(NULL, NULL, NULL, &c) == HRMAP_ERR_NULL && c == NULL, "NULL url");
    CHECK(strstr(hrmap_last_error(), "url") != NULL, "message names the argument");
    CHECK(hrmap_connect(url, NULL, NULL, NULL) == HRMAP_ERR_NULL, "NULL out");
    CHECK(hrmap_connect("not a url", NULL, NULL, &c) == HRMAP_ERR_INVALID_ARGUMENT, "bad URL");
    CHECK(strlen(hrmap_last_error()) > 0, "bad URL message");
    CHECK(hrmap_connect("http://127.0.0.1:1", NULL, NULL, &c) == HRMAP_ERR_CONNECT, "no server");
    CHECK(hrmap_connect("http://127.0.0.1:1", NULL, "not a certificate", &c) != HRMAP_OK, "bad CA");
    CHECK(hrmap_connect(url, NULL, NULL, &c) == HRMAP_OK && c != NULL, "connect");
    CHECK(strlen(hrmap_last_error()) == 0, "a success clears the message");
    CLIENT = c;
    /* Fresh priors, even under valgrind: wait up to 10 s for each refresh. */
    CHECK(hrmap_set_refresh_timeout(c, 0) == HRMAP_ERR_INVALID_ARGUMENT, "a 0 ms timeout");
    CHECK(hrmap_set_refresh_timeout(c, 10000) == HRMAP_OK, "refresh timeout");

    struct priors *p = calloc(1, sizeof *p);
    uint8_t *raster = malloc(HRMAP_RASTER_LEN);
    frame_raster(raster);

    /* Reading: unknown map, NULL client, map and buffers, a pose that is not finite. */
    int rc = hrmap_local_map(c, "no-such-map", 0, 0, 0, p->local_map, p->prior_pos, p->prior_label,
                             p->prior_mask);
    CHECK(rc == HRMAP_ERR_NOT_FOUND, "unknown map: %d", rc);
    CHECK(strstr(hrmap_last_error(), "no-such-map") != NULL, "message names the map");
    CHECK(hrmap_local_map(NULL, MAP, 0, 0, 0, p->local_map, p->prior_pos, p->prior_label,
                          p->prior_mask) == HRMAP_ERR_NULL, "NULL client");
    CHECK(hrmap_local_map(c, NULL, 0, 0, 0, p->local_map, p->prior_pos, p->prior_label,
                          p->prior_mask) == HRMAP_ERR_NULL, "NULL map");
    CHECK(hrmap_local_map(c, MAP, 0, 0, 0, NULL, p->prior_pos, p->prior_label, p->prior_mask) ==
              HRMAP_ERR_NULL, "NULL local_map");
    CHECK(hrmap_local_map(c, MAP, 0, 0, 0, p->local_map, p->prior_pos, p->prior_label, NULL) ==
              HRMAP_ERR_NULL, "NULL prior_mask");
    CHECK(hrmap_local_map(c, MAP, 0.0 / 0.0, 0, 0, p->local_map, p->prior_pos, p->prior_label,
                          p->prior_mask) == HRMAP_ERR_INVALID_ARGUMENT, "NaN pose");

    /* Uploading: a raster value other than 0/1, NULL arguments; nothing queued by them. */
    raster[123] = 2;
    CHECK(hrmap_upload_raster(c, MAP, "c-vehicle", "bad", 1, 0, 0, 0, raster) ==
              HRMAP_ERR_INVALID_ARGUMENT, "a raster value of 2");
    CHECK(strstr(hrmap_last_error(), "raster") != NULL, "message names the raster");
    raster[123] = 0;
    CHECK(hrmap_upload_raster(c, MAP, NULL, "x", 1, 0, 0, 0, raster) == HRMAP_ERR_NULL, "NULL id");
    CHECK(hrmap_upload_raster(c, MAP, "c-vehicle", "x", 1, 0, 0, 0, NULL) == HRMAP_ERR_NULL,
          "NULL raster");
    CHECK(hrmap_flush(NULL, 10) == HRMAP_ERR_NULL, "NULL flush");
    hrmap_stats stats;
    CHECK(hrmap_upload_stats(c, &stats) == HRMAP_OK && stats.accepted == 0, "nothing queued");

    /* A drive along x: 40 frames a metre apart, flushed, all applied. */
    for (int k = 0; k < 40; k++) {
        char upload_id[32];
        snprintf(upload_id, sizeof upload_id, "c-%d", k);
        rc = hrmap_upload_raster(c, MAP, "c-vehicle", upload_id, 1000000LL * k, 80.0 + k, 50.0, 0.0,
                                 raster);
        CHECK(rc == HRMAP_OK, "upload %d: %d", k, rc);
    }
    CHECK(hrmap_flush(c, 20000) == HRMAP_OK, "flush");
    CHECK(hrmap_upload_stats(c, &stats) == HRMAP_OK, "stats");
    /* Each applied once: a slow attempt retried is a duplicate, never a second application. */
    CHECK(stats.applied + stats.duplicates == 40 && stats.rejected == 0 && stats.pending == 0,
          "applied %llu duplicates %llu pending %llu", (unsigned long long)stats.applied,
          (unsigned long long)stats.duplicates, (unsigned long long)stats.pending);

    /* The priors at a pose on the drive, for the Rust side to compare value for value. */
    rc = hrmap_local_map(c, MAP, 100.0, 50.5, 0.1, p->local_map, p->prior_pos, p->prior_label,
                         p->prior_mask);
    CHECK(rc == HRMAP_OK, "priors: %d", rc);
    double ones = 0;
    for (int i = 0; i < HRMAP_LOCAL_MAP_LEN; i++) ones += p->local_map[i];
    CHECK(ones > 100, "the drive is in the priors: %f", ones);
    CHECK(write_file(out_dir, "local_map.f32", p->local_map, sizeof p->local_map) &&
              write_file(out_dir, "prior_pos.i64", p->prior_pos, sizeof p->prior_pos) &&
              write_file(out_dir, "prior_label.f32", p->prior_label, sizeof p->prior_label) &&
              write_file(out_dir, "prior_mask.u8", p->prior_mask, sizeof p->prior_mask),
          "writing the priors to %s", out_dir);

    /* 8 threads sharing the client: reads and uploads at once. */
    pthread_t threads[8];
    for (int t = 0; t < 8; t++)
        CHECK(pthread_create(&threads[t], NULL, worker, (void *)(intptr_t)t) == 0, "thread %d", t);
    for (int t = 0; t < 8; t++) pthread_join(threads[t], NULL);
    CHECK(hrmap_flush(c, 20000) == HRMAP_OK, "flush after the threads");
    CHECK(hrmap_upload_stats(c, &stats) == HRMAP_OK &&
              stats.applied + stats.duplicates == 40 + 8 * 5 && stats.rejected == 0,
          "applied %llu duplicates %llu", (unsigned long long)stats.applied,
          (unsigned long long)stats.duplicates);

    free(raster);
    free(p);
    hrmap_client_free(c);
    hrmap_client_free(NULL);

    options_checks(url, argv[5]);
    printf("ok\n");
    return 0;
}
