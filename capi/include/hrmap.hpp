// HRMap vehicle library, C++ wrapper (header-only, C++17) over the C ABI of hrmap.h.
//
// hrmap::Client owns one hrmap_client (freed by its destructor; move-only). Failures throw
// hrmap::Error, which carries the C code (HRMAP_ERR_*) and the library's message; a stale
// read (HRMAP_STALE) is not an error: local_map returns false and can say why.
// A Client may be used from several threads at once, as the C client may.
#ifndef HRMAP_HPP
#define HRMAP_HPP

#include <array>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "hrmap.h"

namespace hrmap {

// A failed call: code() is one of the HRMAP_ERR_* codes.
class Error : public std::runtime_error {
public:
    Error(int code, const std::string &message) : std::runtime_error(message), code_(code) {}
    int code() const noexcept { return code_; }

private:
    int code_;
};

// The priors of the model contract at a pose, in the layout of hrmap_local_map.
struct Priors {
    std::vector<float> local_map = std::vector<float>(HRMAP_LOCAL_MAP_LEN);
    std::vector<int64_t> prior_pos = std::vector<int64_t>(HRMAP_PRIOR_CELLS);
    std::vector<float> prior_label = std::vector<float>(HRMAP_PRIOR_CELLS * 3);
    std::vector<uint8_t> prior_mask = std::vector<uint8_t>(HRMAP_PRIOR_CELLS);
};

namespace detail {
inline int check(int rc) {
    if (rc < 0) throw Error(rc, hrmap_last_error());
    return rc;
}
}  // namespace detail

class Client {
public:
    // Connects now (throws hrmap::Error with HRMAP_ERR_CONNECT when unreachable). An empty
    // token or CA certificate means none.
    explicit Client(const std::string &url, const std::string &token = "",
                    const std::string &ca_cert_pem = "") {
        detail::check(hrmap_connect(url.c_str(), token.empty() ? nullptr : token.c_str(),
                                    ca_cert_pem.empty() ? nullptr : ca_cert_pem.c_str(),
                                    &client_));
    }
    ~Client() { hrmap_client_free(client_); }
    Client(const Client &) = delete;
    Client &operator=(const Client &) = delete;
    Client(Client &&other) noexcept : client_(std::exchange(other.client_, nullptr)) {}
    Client &operator=(Client &&other) noexcept {
        if (this != &other) {
            hrmap_client_free(client_);
            client_ = std::exchange(other.client_, nullptr);
        }
        return *this;
    }

    // Fills `out` with the priors at the pose: true when the tiles were refreshed, false when
    // they came from the cache (the refresh failed or was late: the reason goes to
    // `*stale_reason` when given).
    bool local_map(const std::string &map, double x_m, double y_m, double yaw_rad, Priors &out,
                   std::string *stale_reason = nullptr) {
        int rc = detail::check(hrmap_local_map(client_, map.c_str(), x_m, y_m, yaw_rad,
                                               out.local_map.data(), out.prior_pos.data(),
                                               out.prior_label.data(), out.prior_mask.data()));
        if (stale_reason) *stale_reason = rc == HRMAP_STALE ? hrmap_last_error() : "";
        return rc == HRMAP_OK;
    }

    // Queues a raster of HRMAP_RASTER_LEN bytes of 0/1 (throws on a wrong size or value).
    void upload_raster(const std::string &map, const std::string &vehicle_id,
                       const std::string &upload_id, int64_t timestamp_ns, double x_m,
                       double y_m, double yaw_rad, const std::vector<uint8_t> &raster) {
        if (raster.size() != HRMAP_RASTER_LEN)
            throw Error(HRMAP_ERR_INVALID_ARGUMENT,
                        "raster: " + std::to_string(raster.size()) + " bytes, not " +
                            std::to_string(HRMAP_RASTER_LEN));
        detail::check(hrmap_upload_raster(client_, map.c_str(), vehicle_id.c_str(),
                                          upload_id.c_str(), timestamp_ns, x_m, y_m, yaw_rad,
                                          raster.data()));
    }

    // Waits until every queued upload is acknowledged (throws HRMAP_ERR_TIMEOUT when not).
    void flush(uint32_t timeout_ms) { detail::check(hrmap_flush(client_, timeout_ms)); }

    hrmap_stats upload_stats() const {
        hrmap_stats s{};
        detail::check(hrmap_upload_stats(client_, &s));
        return s;
    }

    // The C handle, still owned by this object.
    hrmap_client *get() const noexcept { return client_; }

private:
    hrmap_client *client_ = nullptr;
};

inline std::string version() { return hrmap_version(); }

}  // namespace hrmap

#endif  // HRMAP_HPP
