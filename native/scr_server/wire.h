// SCR wire format: parsing client commands and formatting sensor messages.
// Pure string handling, no TORCS types, so it can be unit-tested on its own.
#ifndef RACER_SCR_WIRE_H
#define RACER_SCR_WIRE_H

#include <cstddef>
#include <string>

namespace scr {

// Largest datagram the server reads or writes; longer input is truncated.
constexpr std::size_t kMaxDatagram = 4096;

// A client command. Defaults are those a standard server applies to a
// missing or garbled field.
struct Command {
    double accel = 0.0;   // [0, 1]
    double brake = 0.0;   // [0, 1]
    int gear = 1;         // as sent, truncated toward 0 (-1 reverse, 0 neutral, 1 .. top gear; others ignored)
    double steer = 0.0;   // [-1, 1], +1 full left
    double clutch = 0.0;  // [0, 1]
    double focus = 0.0;   // degrees, [-90, 90]; outside asks for no reading
    int meta = 0;         // 1 asks for a restart
};

// Parse "(accel a)(brake b)..." in any order. Unknown groups are ignored;
// a missing or unparsable value keeps its default. Values are clamped to
// their documented ranges, but the gear, which passes on as the standard server
// passes it. Never throws, never reads past `len`.
Command parse_command(const char* data, std::size_t len);

// Parse the angles of "SCR(init a1 ... a19)". Returns true and fills
// `angles` when exactly 19 finite numbers follow "init"; false otherwise.
bool parse_init_angles(const char* data, std::size_t len, double angles[19]);

// Append "(name v1 v2 ...)" with values printed like an ostream's default
// (six significant digits, %g).
void append_field(std::string& out, const char* name, const double* values, int count);
void append_field(std::string& out, const char* name, double value);

}  // namespace scr

#endif
