#include "wire.h"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>

namespace scr {
namespace {

double clamp(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

// Find "(name " in [data, data+len) and parse the first number after it.
// Returns false when the group is missing or its value is not a finite number.
bool find_number(const char* data, std::size_t len, const char* name, double* out) {
    char key[32];
    int klen = std::snprintf(key, sizeof key, "(%s ", name);
    if (klen <= 0) return false;
    std::string buf(data, len);  // NUL-terminated copy for strtod
    std::size_t pos = buf.find(key);
    if (pos == std::string::npos) return false;
    const char* start = buf.c_str() + pos + klen;
    char* end = nullptr;
    double v = std::strtod(start, &end);
    if (end == start || !std::isfinite(v)) return false;
    while (*end == ' ') ++end;
    if (*end != ')' && *end != ' ') return false;
    *out = v;
    return true;
}

}  // namespace

Command parse_command(const char* data, std::size_t len) {
    if (len > kMaxDatagram) len = kMaxDatagram;
    Command c;
    double v;
    if (find_number(data, len, "accel", &v)) c.accel = clamp(v, 0.0, 1.0);
    if (find_number(data, len, "brake", &v)) c.brake = clamp(v, 0.0, 1.0);
    // as the standard server reads it (an int from the text: 2.6 is 2); the physics ignores a gear the car lacks
    if (find_number(data, len, "gear", &v)) c.gear = static_cast<int>(clamp(v, -1000.0, 1000.0));
    if (find_number(data, len, "steer", &v)) c.steer = clamp(v, -1.0, 1.0);
    if (find_number(data, len, "clutch", &v)) c.clutch = clamp(v, 0.0, 1.0);
    if (find_number(data, len, "focus", &v)) c.focus = clamp(v, -1000.0, 1000.0);
    if (find_number(data, len, "meta", &v)) c.meta = (std::lround(v) == 1) ? 1 : 0;
    return c;
}

bool parse_init_angles(const char* data, std::size_t len, double angles[19]) {
    if (len > kMaxDatagram) len = kMaxDatagram;
    std::string buf(data, len);
    std::size_t pos = buf.find("(init");
    if (pos == std::string::npos) return false;
    const char* p = buf.c_str() + pos + 5;
    for (int i = 0; i < 19; ++i) {
        char* end = nullptr;
        double v = std::strtod(p, &end);
        if (end == p || !std::isfinite(v)) return false;
        angles[i] = v;
        p = end;
    }
    while (*p == ' ') ++p;
    return *p == ')';
}

void append_field(std::string& out, const char* name, const double* values, int count) {
    char num[32];
    out += '(';
    out += name;
    for (int i = 0; i < count; ++i) {
        std::snprintf(num, sizeof num, " %g", values[i]);
        out += num;
    }
    out += ')';
}

void append_field(std::string& out, const char* name, double value) {
    append_field(out, name, &value, 1);
}

}  // namespace scr
