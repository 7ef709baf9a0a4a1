/* The C ABI's TLS client certificate against a real hrmap-server with --auth mtls
 * (tests/c_api.rs builds and runs this):
 *   hrmap_mtls HTTPS_URL MAP CA_PEM_FILE CERT_PEM_FILE KEY_PEM_FILE
 * without a certificate the server lets nothing through; with the vehicle's it uploads,
 * flushes and reads the priors back. Exits 0 when every check held. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"


/* The whole file as a NUL-terminated string (the caller frees it). */
static char *slurp(const char *path) {
    FILE *f = fopen(path, "rb");
    CHECK(f != NULL, "open %s", path);
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *s = malloc((size_t)n + 1);
    CHECK(fread(s, 1, (size_t)n, f) == (size_t)n, "read %s", path);
    s[n] = 0;
    fclose(f);
    return s;
}

int main(int argc, char **argv) {
    CHECK(argc == 6, "usage: hrmap_mtls HTTPS_URL MAP CA CERT KEY");
    const char *url = argv[1], *map = argv[2];
    char *ca = slurp(argv[3]), *cert = slurp(argv[4]), *key = slurp(argv[5]);
    static float local_map[HRMAP_LOCAL_MAP_LEN], prior_label[HRMAP_PRIOR_CELLS * 3];
    static int64_t prior_pos[HRMAP_PRIOR_CELLS];
    static uint8_t prior_mask[HRMAP_PRIOR_CELLS], raster[HRMAP_RASTER_LEN];
    for (int r = 0; r < 200; r++) raster[r * 100 + 44] = 1;

    hrmap_options o;
    hrmap_client *c = NULL;
    hrmap_options_init(&o);
    o.ca_cert_pem = ca;
    o.refresh_timeout_ms = 10000;
    /* Without a client certificate: refused at the handshake or at the call. */
    int rc = hrmap_connect_with(url, &o, &c);
    if (rc == HRMAP_OK) {
        rc = hrmap_local_map(c, map, 0, 0, 0, local_map, prior_pos, prior_label, prior_mask);
        CHECK(rc == HRMAP_ERR_SERVER || rc == HRMAP_ERR_CONNECT, "no certificate: %d", rc);
        hrmap_client_free(c);
    } else {
        CHECK(rc == HRMAP_ERR_CONNECT, "no certificate, connect: %d", rc);
    }

    /* With the vehicle's certificate. */
    o.client_cert_pem = cert;
    o.client_key_pem = key;
    CHECK(hrmap_connect_with(url, &o, &c) == HRMAP_OK, "connect with the certificate");
    for (int k = 0; k < 10; k++) {
        char id[32];
        snprintf(id, sizeof id, "mtls-%d", k);
        CHECK(hrmap_upload_raster(c, map, "car-1", id, k, 50.0 + k, 20.0, 0.0, raster) == HRMAP_OK,
              "upload %d", k);
    }
    CHECK(hrmap_flush(c, 20000) == HRMAP_OK, "flush");
    hrmap_stats stats;
    CHECK(hrmap_upload_stats(c, &stats) == HRMAP_OK &&
              stats.applied + stats.duplicates == 10 && stats.rejected == 0,
          "applied %llu", (unsigned long long)stats.applied);
    CHECK(hrmap_local_map(c, map, 55.0, 20.0, 0.0, local_map, prior_pos, prior_label,
                          prior_mask) == HRMAP_OK, "priors");
    double ones = 0;
    for (int i = 0; i < HRMAP_LOCAL_MAP_LEN; i++) ones += local_map[i];
    CHECK(ones > 50, "the uploads are in the priors: %f", ones);
    hrmap_client_free(c);
    free(ca);
    free(cert);
    free(key);
    printf("ok\n");
    return 0;
}
