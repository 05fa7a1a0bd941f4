// See camera.h for the frame file and the lockstep.
#include "camera.h"

#include <dlfcn.h>
#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#include <raceman.h>

namespace scr {
namespace {

constexpr char kMagic[8] = {'R', 'A', 'C', 'E', 'R', 'C', 'A', 'M'};
constexpr std::uint32_t kVersion = 1;
constexpr std::size_t kHeader = 64, kSlotHeader = 64;
// A time multiplier this small keeps the engine's clock of wall time behind
// for good: every display refresh runs the engine's cap of 2,000 steps.
constexpr double kUnpaced = 1e-9;

// OpenGL's values (gl.h), so the robot builds without GL headers.
constexpr unsigned kGlBack = 0x0405, kGlPackAlignment = 0x0D05, kGlRgb = 0x1907, kGlUnsignedByte = 0x1401,
                   kGlDepthComponent = 0x1902, kGlFloat = 0x1406;

struct FileHeader {
    char magic[8];
    std::uint32_t version, width, height, depth, slots, settle;
};

struct SlotHeader {
    std::atomic<std::uint64_t> begin;
    std::atomic<std::uint64_t> end;
    double time;
};

using ReadPixels = void (*)(int, int, int, int, unsigned, unsigned, void*);
using ReadBuffer = void (*)(unsigned);
using PixelStorei = void (*)(unsigned, int);
using ScrGetSize = void (*)(int*, int*, int*, int*);

struct Camera {
    bool on = false;
    unsigned char* map = nullptr;
    std::size_t map_bytes = 0;
    FileHeader header{};
    std::size_t slot_bytes = 0, depth_offset = 0;  // bytes of a slot; of a slot's start to its depth
    tRmInfo** info = nullptr;
    ReadPixels read_pixels = nullptr;
    ReadBuffer read_buffer = nullptr;
    PixelStorei pixel_store = nullptr;
    ScrGetSize screen_size = nullptr;
    tfGraphicRefresh render = nullptr;  // the graphic engine's own refresh
};

Camera g_camera;

// Stands in for the graphic engine's refresh where the race engine calls it
// (each display update): the scene is rendered only by camera_capture, once a
// tick, so the cameras' smoothing sees the same updates in every run of a
// race; and the first update of a race takes the pacing off, before the
// countdown.
int engine_refresh(Situation*) {
    (*g_camera.info)->_reTimeMult = kUnpaced;
    return 0;
}

[[noreturn]] void fail(const char* what, const char* detail) {
    std::fprintf(stderr, "scr_server camera: %s%s\n", what, detail);
    std::fflush(stderr);
    std::exit(1);
}

std::size_t round64(std::size_t n) { return (n + 63) / 64 * 64; }

template <typename T>
T symbol(const char* name, const char* where) {
    void* p = dlsym(RTLD_DEFAULT, name);
    if (p == nullptr) fail("TORCS has no symbol ", where);
    return reinterpret_cast<T>(p);
}

}  // namespace

bool camera_on() { return g_camera.on; }

void camera_open() {
    Camera& c = g_camera;
    const char* path = std::getenv("RACER_SCR_FRAMES");
    if (c.on || path == nullptr || *path == '\0') return;
    int fd = open(path, O_RDWR);
    if (fd < 0) fail("cannot open the frame file RACER_SCR_FRAMES=", path);
    struct stat st {};
    if (fstat(fd, &st) != 0 || static_cast<std::size_t>(st.st_size) < kHeader) fail("frame file too short: ", path);
    void* map = mmap(nullptr, static_cast<std::size_t>(st.st_size), PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
    close(fd);
    if (map == MAP_FAILED) fail("cannot map the frame file ", path);
    c.map = static_cast<unsigned char*>(map);
    c.map_bytes = static_cast<std::size_t>(st.st_size);
    std::memcpy(&c.header, c.map, sizeof c.header);
    const FileHeader& h = c.header;
    if (std::memcmp(h.magic, kMagic, sizeof kMagic) != 0 || h.version != kVersion)
        fail("not a version-1 racer frame file: ", path);
    std::size_t pixels = static_cast<std::size_t>(h.width) * h.height;
    c.depth_offset = kSlotHeader + round64(pixels * 3);
    c.slot_bytes = c.depth_offset + (h.depth ? round64(pixels * sizeof(float)) : 0);
    if (h.slots == 0 || kHeader + c.slot_bytes * h.slots > static_cast<std::size_t>(st.st_size))
        fail("frame file smaller than its header's slots: ", path);
    c.info = symbol<tRmInfo**>("ReInfo", "ReInfo (libraceengine)");
    c.read_pixels = symbol<ReadPixels>("glReadPixels", "glReadPixels (libGL)");
    c.read_buffer = symbol<ReadBuffer>("glReadBuffer", "glReadBuffer (libGL)");
    c.pixel_store = symbol<PixelStorei>("glPixelStorei", "glPixelStorei (libGL)");
    c.screen_size = symbol<ScrGetSize>("_Z12GfScrGetSizePiS_S_S_", "GfScrGetSize (libtgfclient)");
    c.on = true;
    std::printf("scr_server camera: %ux%u frames%s into %s (%u slots)\n", h.width, h.height,
                h.depth ? " with depth" : "", path, h.slots);
    std::fflush(stdout);
}

void camera_new_race() {
    Camera& c = g_camera;
    if (!c.on) return;
    tRmInfo* info = *c.info;
    if (info == nullptr || info->_reGraphicItf.refresh == nullptr)
        fail("no graphic engine runs: racer starts rendering instances through TORCS's menus", "");
    if (info->_reGraphicItf.refresh != engine_refresh) {
        c.render = info->_reGraphicItf.refresh;
        info->_reGraphicItf.refresh = engine_refresh;
    }
}

void camera_end_race() {
    Camera& c = g_camera;
    if (!c.on) return;
    tRmInfo* info = *c.info;
    if (info != nullptr && info->_reGraphicItf.refresh == engine_refresh) info->_reGraphicItf.refresh = c.render;
    munmap(c.map, c.map_bytes);  // the next race's robot maps the file again
    c = Camera();
}

void camera_capture(Situation* s, unsigned long long seq) {
    Camera& c = g_camera;
    tRmInfo* info = *c.info;
    if (info->_displayMode != RM_DISP_MODE_NORMAL)
        fail("the race's display mode is not 'normal': the race file must not be 'results only'", "");
    int sw = 0, sh = 0, vw = 0, vh = 0;
    c.screen_size(&sw, &sh, &vw, &vh);
    if (vw != static_cast<int>(c.header.width) || vh != static_cast<int>(c.header.height)) {
        char detail[96];
        std::snprintf(detail, sizeof detail, "%dx%d, the frame file %ux%u", vw, vh, c.header.width, c.header.height);
        fail("the window's view does not match the frame size: ", detail);
    }
    if (seq == 1) {
        for (std::uint32_t k = 0; k < c.header.settle; ++k) c.render(s);  // the car waits on the grid
    }
    c.render(s);
    unsigned char* slot = c.map + kHeader + c.slot_bytes * (seq % c.header.slots);
    auto* sh_ = reinterpret_cast<SlotHeader*>(slot);
    sh_->begin.store(seq, std::memory_order_release);
    std::atomic_thread_fence(std::memory_order_release);
    sh_->time = s->currentTime;
    unsigned char* rgb = slot + kSlotHeader;
    int x = (sw - vw) / 2, y = (sh - vh) / 2;
    c.read_buffer(kGlBack);
    c.pixel_store(kGlPackAlignment, 1);
    c.read_pixels(x, y, vw, vh, kGlRgb, kGlUnsignedByte, rgb);
    c.pixel_store(kGlPackAlignment, 4);  // GL's default
    if (c.header.depth) c.read_pixels(x, y, vw, vh, kGlDepthComponent, kGlFloat, slot + c.depth_offset);
    std::atomic_thread_fence(std::memory_order_release);
    sh_->end.store(seq, std::memory_order_release);
}

}  // namespace scr
