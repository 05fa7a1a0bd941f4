// racer's SCR server robot for TORCS 1.3.7: module `scr_server`, driver
// indices 0-9, each answering one SCR client over UDP.
//
// Per-process settings, read from the environment when a race starts:
//   RACER_SCR_BIND        address to bind (default 127.0.0.1, loopback only)
//   RACER_SCR_PORT        port of index 0 (default 3001; index i uses +i)
//   RACER_SCR_TIMEOUT_US  reply timeout in microseconds of wall time
//                         (default 10000, the league setting); 0 or a negative
//                         value makes the server wait for every reply
//                         (synchronous: no tick ever runs on a stale command)
//   RACER_SCR_CLIENT      ADDRESS:PORT of the only client this process obeys
//                         (racer's TorcsInstance sets it to its client's
//                         socket), or a comma-separated list whose entry i is
//                         index i's (an empty entry pins nothing); unset, the
//                         first client to identify is the one, and another
//                         sender may identify only after it has been silent
//                         for 5 s
//   RACER_SCR_EXTRA_FIELDS  1 appends x, y (m), roll, pitch, yaw (rad) and
//                         speedGlobalX, speedGlobalY (m/s) after focus, as
//                         some server builds do (default 0: standard fields only)
//   RACER_SCR_FRAMES      path of a frame file: render every tick and write
//                         its frame there before its message (camera.h; only
//                         in a race started through TORCS's menus)
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>

#include <car.h>
#include <raceman.h>
#include <robot.h>
#include <robottools.h>
#include <tgf.h>
#include <track.h>

#include "camera.h"
#include "rays.h"
#include "wire.h"

namespace {

constexpr int kBots = 10;
constexpr double kTrackRange = 200.0;     // m, range finders and opponents
constexpr double kFocusCooldown = 1.0;    // s of simulated time between focus readings
constexpr int kOpponentSectors = 36;

const char* kBotNames[kBots] = {"scr_server 1", "scr_server 2", "scr_server 3", "scr_server 4",
                                "scr_server 5", "scr_server 6", "scr_server 7", "scr_server 8",
                                "scr_server 9", "scr_server 10"};

struct Link {
    int fd = -1;
    sockaddr_in client{};
    bool has_client = false;
};

struct Driver {
    Link link;
    double angles[19];         // range-finder angles, degrees, negative = left
    scr::Command cmd;          // last command received
    double prev_dist = -1.0;   // distFromStart at the previous tick, m
    double dist_raced = 0.0;   // m
    double next_focus = 0.0;   // simulated time of the next allowed focus reading
    bool restarting = false;
    long timeout_us = 10000;
    bool extra_fields = false;
    tCarElt* car = nullptr;    // this index's car in the current race (null when it does not race)
};

Driver g_drivers[kBots];
tTrack* g_track = nullptr;

// The client of each index, kept across the races of this process: once a
// client has identified, the robot answers and obeys only its address and
// port. Another sender's identification is taken only when this client has
// been silent for kSilence seconds (it quit or crashed); every other
// datagram from anyone else is ignored and counted.
constexpr double kSilence = 5.0;  // s of wall time
struct Peer {
    sockaddr_in addr{};
    bool known = false;
    bool pinned = false;  // given by RACER_SCR_CLIENT: never replaced
    double heard = 0.0;   // monotonic s of its last datagram
};
Peer g_peers[kBots];
long g_ignored[kBots];  // datagrams from other senders, this process

double now_s() {
    timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return static_cast<double>(t.tv_sec) + 1e-9 * static_cast<double>(t.tv_nsec);
}

bool same_sender(const sockaddr_in& a, const sockaddr_in& b) {
    return a.sin_family == b.sin_family && a.sin_port == b.sin_port && a.sin_addr.s_addr == b.sin_addr.s_addr;
}

void log_ignored(int index) {
    std::printf("scr_server %d: ignored %ld datagram(s) from other senders\n", index, g_ignored[index]);
    std::fflush(stdout);
}

// Count a stranger's datagram; the log gets the count at 1, 2, 4, 8, ..., at
// most a second late in between, and at shutdown.
double g_logged_at[kBots];
void ignore_stranger(int index) {
    long n = ++g_ignored[index];
    double t = now_s();
    if ((n & (n - 1)) == 0 || t - g_logged_at[index] >= 1.0) {
        log_ignored(index);
        g_logged_at[index] = t;
    }
}

long env_long(const char* name, long fallback) {
    const char* v = std::getenv(name);
    if (v == nullptr || *v == '\0') return fallback;
    char* end = nullptr;
    long x = std::strtol(v, &end, 10);
    if (*end != '\0') {
        std::fprintf(stderr, "scr_server: %s=%s is not an integer; using %ld\n", name, v, fallback);
        return fallback;
    }
    return x;
}

void die(const char* what, int index) {
    std::fprintf(stderr, "scr_server %d: %s\n", index, what);
    std::exit(1);
}

void send_text(Link& link, const char* data, std::size_t len) {
    if (!link.has_client) return;
    // len + 1: every server datagram ends with one NUL byte.
    sendto(link.fd, data, len + 1, 0, reinterpret_cast<sockaddr*>(&link.client), sizeof link.client);
}

void open_socket(int index) {
    Link& link = g_drivers[index].link;
    const char* bind_addr = std::getenv("RACER_SCR_BIND");
    if (bind_addr == nullptr || *bind_addr == '\0') bind_addr = "127.0.0.1";
    long port = env_long("RACER_SCR_PORT", 3001) + index;
    link.fd = socket(AF_INET, SOCK_DGRAM, 0);
    if (link.fd < 0) die("cannot create a UDP socket", index);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_port = htons(static_cast<uint16_t>(port));
    if (inet_pton(AF_INET, bind_addr, &addr.sin_addr) != 1) {
        std::fprintf(stderr, "scr_server %d: RACER_SCR_BIND=%s is not an IPv4 address\n", index, bind_addr);
        std::exit(1);
    }
    if (bind(link.fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) < 0) {
        std::fprintf(stderr,
                     "scr_server %d: cannot bind UDP %s:%ld: %s. Another TORCS instance or program holds "
                     "this port; stop it or give this instance another port (RACER_SCR_PORT).\n",
                     index, bind_addr, port, std::strerror(errno));
        std::exit(1);
    }
    link.has_client = false;
    std::printf("scr_server %d: waiting for a client on %s:%ld\n", index, bind_addr, port);
    std::fflush(stdout);
}

// Block until a datagram starting with "SCR" arrives from the known client (or
// from anyone, when there is none yet or it has been silent for kSilence s);
// other datagrams are ignored.
void identify(int index) {
    Driver& d = g_drivers[index];
    Peer& peer = g_peers[index];
    char buf[scr::kMaxDatagram];
    for (;;) {
        sockaddr_in from{};
        socklen_t alen = sizeof from;
        ssize_t n = recvfrom(d.link.fd, buf, sizeof buf, 0, reinterpret_cast<sockaddr*>(&from), &alen);
        if (n < 0) {
            if (errno == EINTR) continue;
            die("receive failed while waiting for identification", index);
        }
        bool known = peer.known && same_sender(from, peer.addr);
        if (peer.known && !known && (peer.pinned || now_s() - peer.heard < kSilence)) {
            ignore_stranger(index);
            continue;
        }
        if (n < 3 || std::strncmp(buf, "SCR", 3) != 0) continue;
        d.link.client = from;
        peer.addr = from;
        peer.known = true;
        peer.heard = now_s();
        if (!scr::parse_init_angles(buf, static_cast<std::size_t>(n), d.angles)) {
            for (int i = 0; i < 19; ++i) d.angles[i] = -90.0 + 10.0 * i;
        }
        d.link.has_client = true;
        static const char kIdentified[] = "***identified***";
        send_text(d.link, kIdentified, sizeof kIdentified - 1);
        return;
    }
}

// Wait for one reply of the client within the timeout (forever when
// synchronous) and parse it. Returns false when no reply came in time.
// Datagrams from any other sender are ignored and counted. A repeated
// identification that arrives after the client was identified is not a
// reply: it is skipped, so a client that retried its identification does not
// end up one tick behind. Neither moves the deadline.
bool receive_command(int index, scr::Command* out) {
    Driver& d = g_drivers[index];
    pollfd p{d.link.fd, POLLIN, 0};
    timespec left{d.timeout_us / 1000000L, (d.timeout_us % 1000000L) * 1000L};
    timespec start;
    clock_gettime(CLOCK_MONOTONIC, &start);
    char buf[scr::kMaxDatagram];
    for (;;) {
        int r = ppoll(&p, 1, d.timeout_us > 0 ? &left : nullptr, nullptr);
        if (r < 0 && errno == EINTR) continue;
        if (r <= 0) return false;
        sockaddr_in from{};
        socklen_t alen = sizeof from;
        ssize_t n = recvfrom(d.link.fd, buf, sizeof buf, 0, reinterpret_cast<sockaddr*>(&from), &alen);
        if (n < 0) return false;  // longer datagrams are truncated
        bool stranger = !same_sender(from, d.link.client);
        if (stranger) ignore_stranger(index);
        if (stranger || (n >= 3 && std::strncmp(buf, "SCR", 3) == 0)) {
            if (d.timeout_us > 0) {
                timespec now;
                clock_gettime(CLOCK_MONOTONIC, &now);
                long spent_ns = (now.tv_sec - start.tv_sec) * 1000000000L + (now.tv_nsec - start.tv_nsec);
                long rest_ns = d.timeout_us * 1000L - spent_ns;
                if (rest_ns <= 0) return false;
                left = {rest_ns / 1000000000L, rest_ns % 1000000000L};
            }
            continue;
        }
        g_peers[index].heard = now_s();
        *out = scr::parse_command(buf, static_cast<std::size_t>(n));
        return true;
    }
}

double track_pos(const tCarElt* car) { return 2.0 * car->_trkPos.toMiddle / car->_trkPos.seg->width; }

void opponents(const tCarElt* car, const tSituation* s, double out[kOpponentSectors]) {
    for (int i = 0; i < kOpponentSectors; ++i) out[i] = kTrackRange;
    for (int i = 0; i < s->_ncars; ++i) {
        const tCarElt* o = s->cars[i];
        if (o == car) continue;
        double dx = o->_pos_X - car->_pos_X, dy = o->_pos_Y - car->_pos_Y;
        double dist = std::sqrt(dx * dx + dy * dy);
        if (dist <= 0.0 || dist >= kTrackRange) continue;
        // Bearing relative to the car's heading, degrees in (-180, 180], negative = left.
        double rel = car->_yaw * 180.0 / M_PI - std::atan2(dy, dx) * 180.0 / M_PI;
        while (rel >= 180.0) rel -= 360.0;
        while (rel <= -180.0) rel += 360.0;
        int sector = static_cast<int>((180.0 + rel) / (360.0 / kOpponentSectors));
        if (sector >= 0 && sector < kOpponentSectors && dist < out[sector]) out[sector] = dist;
    }
}

void range_finders(const tCarElt* car, const double* angles_deg, int count, double* out) {
    tTrkLocPos pos = car->_trkPos;
    // Car heading relative to the track direction, rad, positive to the left.
    double yaw_rel = car->_yaw - RtTrackSideTgAngleL(&pos);
    for (int i = 0; i < count; ++i) {
        double phi = yaw_rel - angles_deg[i] * M_PI / 180.0;
        NORM_PI_PI(phi);
        out[i] = scr::ray_to_edge(pos.seg, pos.toLeft, pos.toStart, phi, kTrackRange);
    }
}

std::string sensor_message(Driver& d, const tCarElt* car, const tSituation* s) {
    double tp = track_pos(car);
    bool on_track = tp >= -1.0 && tp <= 1.0;

    double angle = RtTrackSideTgAngleL(const_cast<tTrkLocPos*>(&car->_trkPos)) - car->_yaw;
    NORM_PI_PI(angle);

    double dist = car->race.distFromStartLine;
    if (d.prev_dist < 0) d.prev_dist = dist;
    double step = dist - d.prev_dist;
    if (step > 100) step -= g_track->length;
    if (step < -100) step += g_track->length;
    d.dist_raced += step;
    d.prev_dist = dist;

    double track[19], focus[5], opp[kOpponentSectors], spin[4];
    for (int i = 0; i < 19; ++i) track[i] = -1.0;
    for (int i = 0; i < 5; ++i) focus[i] = -1.0;
    if (on_track) {
        range_finders(car, d.angles, 19, track);
        bool requested = d.cmd.focus >= -90.0 && d.cmd.focus <= 90.0;
        double now = car->_curLapTime;
        if (requested && now >= d.next_focus && now >= 0.0) {
            double beams[5];
            for (int i = 0; i < 5; ++i) beams[i] = d.cmd.focus + (i - 2);
            range_finders(car, beams, 5, focus);
            d.next_focus = now + kFocusCooldown;
        }
    }
    opponents(car, s, opp);
    for (int i = 0; i < 4; ++i) spin[i] = car->_wheelSpinVel(i);

    std::string m;
    m.reserve(1024);
    scr::append_field(m, "angle", angle);
    scr::append_field(m, "curLapTime", car->_curLapTime);
    scr::append_field(m, "damage", car->_dammage);
    scr::append_field(m, "distFromStart", dist);
    scr::append_field(m, "distRaced", d.dist_raced);
    scr::append_field(m, "fuel", car->_fuel);
    scr::append_field(m, "gear", car->_gear);
    scr::append_field(m, "lastLapTime", car->_lastLapTime);
    scr::append_field(m, "opponents", opp, kOpponentSectors);
    scr::append_field(m, "racePos", car->race.pos);
    scr::append_field(m, "rpm", car->_enginerpm * 10.0);
    scr::append_field(m, "speedX", car->_speed_x * 3.6);
    scr::append_field(m, "speedY", car->_speed_y * 3.6);
    scr::append_field(m, "speedZ", car->_speed_z * 3.6);
    scr::append_field(m, "track", track, 19);
    scr::append_field(m, "trackPos", tp);
    scr::append_field(m, "wheelSpinVel", spin, 4);
    scr::append_field(m, "z", car->_pos_Z - RtTrackHeightL(const_cast<tTrkLocPos*>(&car->_trkPos)));
    scr::append_field(m, "focus", focus, 5);
    if (d.extra_fields) {
        scr::append_field(m, "x", car->_pos_X);
        scr::append_field(m, "y", car->_pos_Y);
        scr::append_field(m, "roll", car->_roll);
        scr::append_field(m, "pitch", car->_pitch);
        scr::append_field(m, "yaw", car->_yaw);
        scr::append_field(m, "speedGlobalX", car->_speed_X);  // m/s, as the standard extra fields
        scr::append_field(m, "speedGlobalY", car->_speed_Y);
    }
    return m;
}

void apply(const scr::Command& c, tCarElt* car) {
    car->_accelCmd = static_cast<tdble>(c.accel);
    car->_brakeCmd = static_cast<tdble>(c.brake);
    car->_gearCmd = c.gear;  // as the standard server: the physics keeps the gear when the car has no such one
    car->_steerCmd = static_cast<tdble>(c.steer);
    car->_clutchCmd = static_cast<tdble>(c.clutch);
}

// An unpatched engine cannot restart a race in place, so a restart ends the
// race; the next race of the race file starts at the grid and waits for a
// client. During the countdown (negative time) the engine resets the race
// state every step, so the clock is moved to the green light as well.
void end_race_now(tSituation* s) {
    if (s->currentTime < 0) s->currentTime = 0;
    s->_raceState = RM_RACE_ENDED;
}

// The track's centre-line length and width, for the client's side of racer
// (the SCR messages carry distances but not the lap's length); one line in
// TORCS's log that racer.envs.torcs.instance reads.
void new_track(int index, tTrack* track, void*, void** car_params, tSituation*) {
    g_track = track;
    *car_params = nullptr;
    std::printf("scr_server %d: track %s length %.4f m width %.4f m\n", index, track->internalname,
                static_cast<double>(track->length), static_cast<double>(track->width));
    std::fflush(stdout);
}

// RACER_SCR_CLIENT=ADDRESS:PORT pins the client of every index of this
// process; ADDRESS:PORT,ADDRESS:PORT,... pins index i to entry i.
void pin_client(int index) {
    const char* v = std::getenv("RACER_SCR_CLIENT");
    if (v == nullptr || *v == '\0' || g_peers[index].pinned) return;
    std::string text(v);
    if (text.find(',') != std::string::npos) {
        std::size_t begin = 0;
        for (int i = 0; i < index && begin != std::string::npos; ++i) {
            begin = text.find(',', begin);
            if (begin != std::string::npos) ++begin;
        }
        if (begin == std::string::npos) return;
        std::size_t end = text.find(',', begin);
        text = text.substr(begin, end == std::string::npos ? std::string::npos : end - begin);
        if (text.empty()) return;
    }
    std::size_t colon = text.rfind(':');
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    char* end = nullptr;
    long port = colon == std::string::npos ? -1 : std::strtol(text.c_str() + colon + 1, &end, 10);
    if (colon == std::string::npos || *end != '\0' || port <= 0 || port > 65535 ||
        inet_pton(AF_INET, text.substr(0, colon).c_str(), &addr.sin_addr) != 1) {
        std::fprintf(stderr, "scr_server %d: RACER_SCR_CLIENT=%s is not IPV4:PORT\n", index, v);
        std::exit(1);
    }
    addr.sin_port = htons(static_cast<uint16_t>(port));
    g_peers[index].addr = addr;
    g_peers[index].known = true;
    g_peers[index].pinned = true;
}

// TORCS loads the robot afresh for each race, so its memory of an unpinned
// client would end with the race and a stranger could identify at once in the
// next. The process's environment outlives the module: shutdown_driver keeps
// the client there (RACER_SCR_PEER_<index> = address port heard) and the next
// race's new_race takes it back, guard included.
void keep_peer(int index) {
    const Peer& peer = g_peers[index];
    if (!peer.known || peer.pinned) return;
    char name[32], value[96];
    std::snprintf(name, sizeof name, "RACER_SCR_PEER_%d", index);
    std::snprintf(value, sizeof value, "%u %u %.6f", static_cast<unsigned>(peer.addr.sin_addr.s_addr),
                  static_cast<unsigned>(peer.addr.sin_port), peer.heard);
    setenv(name, value, 1);
}

void recall_peer(int index) {
    Peer& peer = g_peers[index];
    char name[32];
    std::snprintf(name, sizeof name, "RACER_SCR_PEER_%d", index);
    const char* v = std::getenv(name);
    unsigned addr = 0, port = 0;
    double heard = 0.0;
    if (peer.known || v == nullptr || std::sscanf(v, "%u %u %lf", &addr, &port, &heard) != 3) return;
    peer.addr = sockaddr_in{};
    peer.addr.sin_family = AF_INET;
    peer.addr.sin_addr.s_addr = addr;
    peer.addr.sin_port = static_cast<uint16_t>(port);
    peer.heard = heard;
    peer.known = true;
}

double g_tick_time = -1e30;  // s->currentTime of the tick exchanged last (drive, exchange_tick)
unsigned long long g_frame_seq = 0;  // ticks of this race with a frame (camera.h), 1 = the first
const tSituation* g_situation = nullptr;  // the race's situation (drive)
bool g_standings_logged = false;  // this race's standings are in the log (log_standings)

void log_standings();

void new_race(int index, tCarElt* car, tSituation*) {
    g_tick_time = -1e30;
    g_frame_seq = 0;
    g_situation = nullptr;
    g_standings_logged = false;
    Driver& d = g_drivers[index];
    Link keep = d.link;
    d = Driver();
    d.link = keep;
    d.car = car;
    d.timeout_us = env_long("RACER_SCR_TIMEOUT_US", 10000);
    d.extra_fields = env_long("RACER_SCR_EXTRA_FIELDS", 0) == 1;
    pin_client(index);
    recall_peer(index);
    scr::camera_open();
    scr::camera_new_race();
    open_socket(index);
    identify(index);
}

// One tick of every racer car in this race at once: all sensor messages go
// out (computed before any command of the tick is applied, so each sees the
// same instant) before any reply is awaited. Each client still receives one
// message a tick and answers it, as the protocol has it; its clients can
// simulate side by side instead of in turn.
void exchange_tick(tSituation* s) {
    if (scr::camera_on()) scr::camera_capture(s, ++g_frame_seq);  // the frame is in place before the message
    for (Driver& d : g_drivers) {
        if (d.car == nullptr || d.restarting) continue;
        std::string m = sensor_message(d, d.car, s);
        send_text(d.link, m.data(), m.size());
    }
    for (int index = 0; index < kBots; ++index) {
        Driver& d = g_drivers[index];
        if (d.car == nullptr || d.restarting) continue;
        scr::Command c;
        if (receive_command(index, &c)) {
            d.cmd = c;
            if (c.meta == 1) {
                static const char kRestart[] = "***restart***";
                send_text(d.link, kRestart, sizeof kRestart - 1);
                d.restarting = true;
                log_standings();  // now: the engine simulates on for up to 2 s before it ends the race
            }
        }
    }
}

void drive(int index, tCarElt* car, tSituation* s) {
    Driver& d = g_drivers[index];
    if (s->currentTime != g_tick_time) {  // the first of racer's cars the engine asks at this tick
        g_tick_time = s->currentTime;
        g_situation = s;
        exchange_tick(s);
    }
    if (d.restarting) end_race_now(s);
    apply(d.cmd, car);
}

void end_race(int, tCarElt*, tSituation*) {}

// The standings when a race ends, every car's (built-in robots' too, whose
// damage SCR does not report): a header line and one line per car in
// position order, written once a race, at the tick a client asks for a
// restart (the console engine simulates on for up to 2 s of race time before
// it ends the race: the standings would hold what the cars did meanwhile), or
// else by the first of racer's cars shut down; racer's
// TorcsInstance.standings() reads them from TORCS's log.

void log_standings() {
    const tSituation* s = g_situation;
    if (g_standings_logged || s == nullptr || s->cars == nullptr) return;
    g_standings_logged = true;
    std::printf("scr_server: standings of %d cars at %.3f s\n", s->_ncars, s->currentTime);
    for (int i = 0; i < s->_ncars; ++i) {
        const tCarElt* c = s->cars[i];
        std::printf("scr_server: car pos %d module %s index %d laps %d damage %d best %.3f finished %d name %s\n",
                    c->_pos, c->_modName, c->_driverIndex, c->_laps, c->_dammage,
                    static_cast<double>(c->_bestLapTime), (c->_state & RM_CAR_STATE_FINISH) ? 1 : 0, c->_name);
    }
    std::fflush(stdout);
}

void shutdown_driver(int index) {
    log_standings();
    scr::camera_end_race();
    Driver& d = g_drivers[index];
    if (!d.restarting) {
        static const char kShutdown[] = "***shutdown***";
        send_text(d.link, kShutdown, sizeof kShutdown - 1);
    }
    if (d.link.fd >= 0) close(d.link.fd);
    d.link = Link();
    d.car = nullptr;
    keep_peer(index);
    if (g_ignored[index] > 0) log_ignored(index);
}

int init_interface(int index, void* pt) {
    tRobotItf* itf = static_cast<tRobotItf*>(pt);
    itf->rbNewTrack = new_track;
    itf->rbNewRace = new_race;
    itf->rbDrive = drive;
    itf->rbPitCmd = nullptr;
    itf->rbEndRace = end_race;
    itf->rbShutdown = shutdown_driver;
    itf->index = index;
    return 0;
}

}  // namespace

extern "C" int scr_server(tModInfo* info) {
    std::memset(info, 0, kBots * sizeof(tModInfo));
    for (int i = 0; i < kBots; ++i) {
        info[i].name = strdup(kBotNames[i]);  // the engine frees these on unload
        info[i].desc = strdup("racer SCR server");
        info[i].fctInit = init_interface;
        info[i].gfId = ROB_IDENT;
        info[i].index = i;
    }
    return 0;
}
