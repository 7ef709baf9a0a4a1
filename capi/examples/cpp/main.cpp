// A vehicle's loop through the C++ wrapper: drive 30 frames along x uploading each frame's
// raster, flush, then read the priors at a pose on the drive and print what they hold.
//     hrmap_example URL MAP
// Prints `kept CELLS ones LOCAL fnv H1 H2 H3 H4` (FNV-1a 64 of the bytes of local_map,
// prior_pos, prior_label and prior_mask) so a test can compare the priors with the Rust
// client's; exits 1 with the library's message on any error.
#include <cstdio>
#include <string>
#include <vector>

#include "hrmap.hpp"

static uint64_t fnv1a(uint64_t h, const void *data, size_t len) {
    const unsigned char *p = static_cast<const unsigned char *>(data);
    for (size_t i = 0; i < len; i++) {
        h ^= p[i];
        h *= 1099511628211ULL;
    }
    return h;
}

int main(int argc, char **argv) {
    if (argc != 3) {
        std::fprintf(stderr, "usage: hrmap_example URL MAP\n");
        return 2;
    }
    const std::string map = argv[2];
    try {
        hrmap::Client client(argv[1]);
        // A divider 1.65 m left of the ego, along the heading, in every frame.
        std::vector<uint8_t> raster(HRMAP_RASTER_LEN, 0);
        for (int r = 0; r < 200; r++) raster[r * 100 + 44] = 1;
        for (int k = 0; k < 30; k++)
            client.upload_raster(map, "cpp-vehicle", "cpp-" + std::to_string(k), 1000000LL * k,
                                 200.0 + k, 80.0, 0.0, raster);
        client.flush(20000);
        // Each applied once (a slow attempt retried counts as a duplicate).
        hrmap_stats s = client.upload_stats();
        if (s.applied + s.duplicates != 30 || s.rejected != 0)
            throw hrmap::Error(HRMAP_ERR_INTERNAL, "not every upload applied");

        hrmap::Priors priors;
        std::string stale;
        if (!client.local_map(map, 215.0, 80.0, 0.05, priors, &stale))
            std::fprintf(stderr, "stale priors: %s\n", stale.c_str());
        size_t kept = 0;
        double ones = 0;
        for (uint8_t m : priors.prior_mask) kept += m;
        for (float v : priors.local_map) ones += v;
        const uint64_t basis = 14695981039346656037ULL;
        uint64_t h[4] = {
            fnv1a(basis, priors.local_map.data(), priors.local_map.size() * sizeof(float)),
            fnv1a(basis, priors.prior_pos.data(), priors.prior_pos.size() * sizeof(int64_t)),
            fnv1a(basis, priors.prior_label.data(), priors.prior_label.size() * sizeof(float)),
            fnv1a(basis, priors.prior_mask.data(), priors.prior_mask.size()),
        };
        std::printf("kept %zu ones %.0f fnv %016llx %016llx %016llx %016llx\n", kept, ones,
                    (unsigned long long)h[0], (unsigned long long)h[1], (unsigned long long)h[2],
                    (unsigned long long)h[3]);

        // An error is an exception with the C code.
        try {
            client.local_map("no-such-map", 0, 0, 0, priors);
            return 1;
        } catch (const hrmap::Error &e) {
            if (e.code() != HRMAP_ERR_NOT_FOUND) throw;
        }
        return 0;
    } catch (const hrmap::Error &e) {
        std::fprintf(stderr, "hrmap error %d: %s\n", e.code(), e.what());
        return 1;
    }
}
