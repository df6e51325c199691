// image.cc - the OpenImageIO shim behind client/image.h.
//
// The one C++ file of the project.  Every exported function catches every
// exception: OpenImageIO and the standard library may throw (bad_alloc at
// least), and unwinding into C frames is undefined behaviour.

#include "client/image.h"

#include <OpenImageIO/imageio.h>

#include <cstdio>
#include <cstring>
#include <exception>
#include <memory>
#include <new>
#include <string>
#include <strings.h>
#include <vector>

namespace {

enum class Kind { None, Rgb8, Exr };

// The extension part of path ("" if none): what follows the last dot of the
// last path component.
const char *extension_of(const char *path)
{
    const char *slash = std::strrchr(path, '/');
    const char *base = slash ? slash + 1 : path;
    const char *dot = std::strrchr(base, '.');
    return (dot && dot != base) ? dot : "";
}

Kind kind_of(const char *path)
{
    static const char *const rgb8[] = {".png", ".tif", ".tiff", ".jpg", ".jpeg", ".ppm"};
    const char *ext = extension_of(path);
    for (const char *e : rgb8)
        if (strcasecmp(ext, e) == 0)
            return Kind::Rgb8;
    if (strcasecmp(ext, ".exr") == 0)
        return Kind::Exr;
    return Kind::None;
}

void set_err(char *err, const std::string &msg)
{
    if (err)
        std::snprintf(err, BT_ERR_LEN, "%s", msg.c_str());
}

// OpenImageIO's messages may span lines; the project's are one line.
std::string one_line(std::string s)
{
    while (!s.empty() && (s.back() == '\n' || s.back() == ' '))
        s.pop_back();
    for (char &c : s)
        if (c == '\n')
            c = ' ';
    return s.empty() ? std::string("unknown OpenImageIO error") : s;
}

int check_path(const char *path, char *err)
{
    if (!path || !*path) {
        set_err(err, "output file name is empty");
        return -1;
    }
    if (kind_of(path) == Kind::None) {
        const char *ext = extension_of(path);
        set_err(err, std::string(path) + ": unknown image format '" + (*ext ? ext : "(none)") +
                         "': use one of " BT_IMAGE_EXTENSIONS);
        return -1;
    }
    return 0;
}

int write_image(const char *path, uint32_t w, uint32_t h, const uint8_t *rgb, const float *depth,
                char *err)
{
    using namespace OIIO;
    if (check_path(path, err) != 0)
        return -1;
    if (!rgb || w == 0 || h == 0 || w > INT32_MAX || h > INT32_MAX) {
        set_err(err, std::string(path) + ": no image to write (" + std::to_string(w) + "x" +
                         std::to_string(h) + ")");
        return -1;
    }
    const bool exr = kind_of(path) == Kind::Exr;
    const bool with_z = exr && depth;

    auto out = ImageOutput::create(path);
    if (!out) {
        set_err(err, std::string(path) + ": " + one_line(OIIO::geterror()));
        return -1;
    }

    const int nch = with_z ? 4 : 3;
    ImageSpec spec(int(w), int(h), nch, exr ? TypeDesc::FLOAT : TypeDesc::UINT8);
    spec.channelnames = {"R", "G", "B"};
    if (with_z) {
        spec.channelnames.push_back("Z");
        spec.z_channel = 3;
    }
    spec.attribute("Software", "backtrace btclient");

    if (!out->open(path, spec)) {
        set_err(err, std::string(path) + ": " + one_line(out->geterror()));
        return -1;
    }

    bool ok = true;
    if (!exr) {
        ok = out->write_image(TypeDesc::UINT8, rgb);
    } else {
        // Converted one row at a time so a 4K frame does not need a second
        // full-size float copy; OpenEXR scanline files take rows in order.
        std::vector<float> row(size_t(w) * size_t(nch));
        for (uint32_t y = 0; ok && y < h; y++) {
            const uint8_t *src = rgb + size_t(y) * w * 3;
            const float *zsrc = with_z ? depth + size_t(y) * w : nullptr;
            for (uint32_t x = 0; x < w; x++) {
                float *px = &row[size_t(x) * nch];
                px[0] = src[3 * x] / 255.0f;
                px[1] = src[3 * x + 1] / 255.0f;
                px[2] = src[3 * x + 2] / 255.0f;
                if (zsrc)
                    px[3] = zsrc[x];
            }
            ok = out->write_scanline(int(y), 0, TypeDesc::FLOAT, row.data());
        }
    }
    if (!ok) {
        set_err(err, std::string(path) + ": " + one_line(out->geterror()));
        out->close();
        return -1;
    }
    if (!out->close()) {
        set_err(err, std::string(path) + ": " + one_line(out->geterror()));
        return -1;
    }
    return 0;
}

} // namespace

extern "C" int bt_image_check_path(const char *path, char err[BT_ERR_LEN])
{
    try {
        return check_path(path, err);
    } catch (const std::exception &e) {
        set_err(err, std::string("image: ") + e.what());
    } catch (...) {
        set_err(err, "image: unexpected exception");
    }
    return -1;
}

extern "C" int bt_image_is_exr(const char *path)
{
    try {
        return path && kind_of(path) == Kind::Exr;
    } catch (...) {
        return 0;
    }
}

extern "C" int bt_image_write(const char *path, uint32_t width, uint32_t height,
                              const uint8_t *rgb, const float *depth, char err[BT_ERR_LEN])
{
    try {
        return write_image(path, width, height, rgb, depth, err);
    } catch (const std::bad_alloc &) {
        set_err(err, std::string(path ? path : "image") + ": out of memory");
    } catch (const std::exception &e) {
        set_err(err, std::string(path ? path : "image") + ": " + e.what());
    } catch (...) {
        set_err(err, std::string(path ? path : "image") + ": unexpected exception");
    }
    return -1;
}

struct bt_anim {
    std::string path;
    std::unique_ptr<OIIO::ImageOutput> out;
    OIIO::ImageSpec spec;
    unsigned frames = 0;
};

extern "C" int bt_image_is_gif(const char *path)
{
    return path && strcasecmp(extension_of(path), ".gif") == 0;
}

extern "C" bt_anim *bt_anim_open(const char *path, uint32_t width, uint32_t height, unsigned fps,
                                 char err[BT_ERR_LEN])
{
    try {
        using namespace OIIO;
        if (!bt_image_is_gif(path)) {
            set_err(err, std::string(path ? path : "") + ": an animation is written as .gif");
            return nullptr;
        }
        if (width == 0 || height == 0 || width > INT32_MAX || height > INT32_MAX || fps == 0) {
            set_err(err, std::string(path) + ": no frames to write");
            return nullptr;
        }
        auto a = std::make_unique<bt_anim>();
        a->path = path;
        a->out = ImageOutput::create(path);
        if (!a->out) {
            set_err(err, std::string(path) + ": " + one_line(OIIO::geterror()));
            return nullptr;
        }
        if (!a->out->supports("multiimage") || !a->out->supports("appendsubimage")) {
            set_err(err, std::string(path) + ": this OpenImageIO's " + a->out->format_name() +
                             " writer cannot append subimages");
            return nullptr;
        }
        a->spec = ImageSpec(int(width), int(height), 3, TypeDesc::UINT8);
        int rate[2] = {int(fps), 1};
        a->spec.attribute("FramesPerSecond", TypeRational, rate);
        a->spec.attribute("gif:LoopCount", 0); // 0: loop forever
        a->spec.attribute("Software", "backtrace btclient");
        return a.release();
    } catch (const std::exception &e) {
        set_err(err, std::string("image: ") + e.what());
    } catch (...) {
        set_err(err, "image: unexpected exception");
    }
    return nullptr;
}

extern "C" int bt_anim_frame(bt_anim *a, const uint8_t *rgb, char err[BT_ERR_LEN])
{
    try {
        using namespace OIIO;
        auto mode = a->frames == 0 ? ImageOutput::Create : ImageOutput::AppendSubimage;
        if (!a->out->open(a->path, a->spec, mode) || !a->out->write_image(TypeDesc::UINT8, rgb)) {
            set_err(err, a->path + ": frame " + std::to_string(a->frames) + ": " +
                             one_line(a->out->geterror()));
            return -1;
        }
        a->frames++;
        return 0;
    } catch (const std::exception &e) {
        set_err(err, a->path + ": " + e.what());
    } catch (...) {
        set_err(err, a->path + ": unexpected exception");
    }
    return -1;
}

extern "C" int bt_anim_close(bt_anim *a, char err[BT_ERR_LEN])
{
    int rc = 0;
    try {
        if (a && a->frames > 0 && !a->out->close()) {
            set_err(err, a->path + ": " + one_line(a->out->geterror()));
            rc = -1;
        }
    } catch (...) {
        set_err(err, "image: unexpected exception closing the animation");
        rc = -1;
    }
    delete a;
    return rc;
}

extern "C" const char *bt_image_library_version(void)
{
    static char buf[32];
    try {
        int v = OIIO::openimageio_version(); // 10000 * major + 100 * minor + patch
        std::snprintf(buf, sizeof buf, "%d.%d.%d", v / 10000, v / 100 % 100, v % 100);
    } catch (...) {
        std::snprintf(buf, sizeof buf, "unknown");
    }
    return buf;
}
