// image.cc - the OpenImageIO shim behind client/image.h.
//
// The one C++ file of the project.  Every exported function catches every
// exception: OpenImageIO and the standard library may throw (bad_alloc at
// least), and unwinding into C frames is undefined behaviour.

#include "client/image.h"

#include <OpenImageIO/imageio.h>

#include <cmath>
#include <OpenImageIO/filesystem.h>

#include <cerrno>
#include <climits>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <exception>
#include <fcntl.h>
#include <memory>
#include <new>
#include <string>
#include <strings.h>
#include <sys/stat.h>
#include <unistd.h>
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

// ---- writing a file whole ------------------------------------------------
//
// An image goes to a temporary file beside its final name, and is renamed
// onto that name only once OpenImageIO has finished it and every byte is in
// the file: until then the old file, if any, stays as it was, whatever
// happens (a full disk, a signal, a crash).  OpenImageIO's own file writer
// does not look at what fwrite returns, so its formats would finish "fine"
// on a full disk; the bytes go through FdProxy instead, which checks every
// write(2) and keeps the first failure's errno.

// The temporaries being written now, readable from a signal handler
// (bt_image_drop_temps): fixed arrays, each slot published by its flag.
constexpr int kSlots = 4;
char g_temp[kSlots][PATH_MAX];
volatile sig_atomic_t g_temp_used[kSlots];
const volatile sig_atomic_t *g_cancel;

bool cancelled() { return g_cancel && *g_cancel; }

class TempFile {
public:
    TempFile() = default;
    TempFile(const TempFile &) = delete;
    TempFile &operator=(const TempFile &) = delete;
    ~TempFile() { abandon(); }

    // Creates ".NAME.tmp-PID.EXT" beside path (the extension kept: it is
    // what picks the format).  0, or -1 with err naming path.
    int create(const char *path, char *err)
    {
        final_ = path;
        const char *slash = std::strrchr(path, '/');
        std::string dir(path, slash ? size_t(slash + 1 - path) : 0);
        std::string base(slash ? slash + 1 : path);
        size_t dot = base.rfind('.');
        if (dot == 0 || dot == std::string::npos)
            dot = base.size();
        for (int k = 0; k < 100; k++) {
            std::string name = dir + "." + base.substr(0, dot) + ".tmp-" +
                               std::to_string(long(getpid())) +
                               (k ? "-" + std::to_string(k) : std::string()) + base.substr(dot);
            if (name.size() >= PATH_MAX) {
                set_err(err, final_ + ": " + std::strerror(ENAMETOOLONG));
                return -1;
            }
            int slot = -1;
            for (int i = 0; i < kSlots && slot < 0; i++)
                if (!g_temp_used[i])
                    slot = i;
            if (slot < 0) {
                set_err(err, final_ + ": too many files open for writing");
                return -1;
            }
            // published before the file exists, so a signal cannot leave it
            std::memcpy(g_temp[slot], name.c_str(), name.size() + 1);
            g_temp_used[slot] = 1;
            fd_ = ::open(name.c_str(), O_RDWR | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
            if (fd_ >= 0) {
                slot_ = slot;
                tmp_ = name;
                // a file that was there keeps its permissions
                struct stat st;
                if (::stat(path, &st) == 0 && S_ISREG(st.st_mode))
                    (void)::fchmod(fd_, st.st_mode & 07777);
                return 0;
            }
            int e = errno;
            g_temp_used[slot] = 0;
            if (e != EEXIST) {
                set_err(err, final_ + ": " + std::strerror(e));
                return -1;
            }
        }
        set_err(err, final_ + ": no free temporary name beside it");
        return -1;
    }

    int fd() const { return fd_; }
    const std::string &tmp() const { return tmp_; }
    const std::string &path() const { return final_; }
    int failed() const { return errno_; }
    void fail(int e)
    {
        if (!errno_)
            errno_ = e;
    }

    // The message for a failure: what write(2) said if it said anything,
    // else what OpenImageIO said.
    std::string why(const std::string &oiio) const
    {
        if (errno_ == ECANCELED)
            return final_ + ": interrupted";
        if (errno_)
            return final_ + ": " + std::strerror(errno_);
        return final_ + ": " + one_line(oiio);
    }

    // Makes the file durable and renames it onto the final name.
    int commit(char *err)
    {
        if (!errno_ && cancelled())
            errno_ = ECANCELED;
        if (!errno_ && ::fsync(fd_) != 0 && errno != EINVAL && errno != EROFS)
            errno_ = errno;
        int fd = fd_;
        fd_ = -1;
        if (::close(fd) != 0 && !errno_)
            errno_ = errno;
        if (!errno_ && ::rename(tmp_.c_str(), final_.c_str()) != 0)
            errno_ = errno;
        if (errno_) {
            set_err(err, why(""));
            abandon();
            return -1;
        }
        release();
        return 0;
    }

    // Removes the temporary (a no-op once committed).
    void abandon()
    {
        if (fd_ >= 0)
            ::close(fd_);
        fd_ = -1;
        if (!tmp_.empty())
            ::unlink(tmp_.c_str());
        release();
    }

private:
    void release()
    {
        if (slot_ >= 0)
            g_temp_used[slot_] = 0;
        slot_ = -1;
        tmp_.clear();
    }

    std::string final_, tmp_;
    int fd_ = -1, slot_ = -1, errno_ = 0;
};

// OpenImageIO's I/O, on the temporary's descriptor, every call checked.
// After the first failure nothing more is written (and the writer is told
// so by a short count); TempFile keeps the errno for the message.
class FdProxy final : public OIIO::Filesystem::IOProxy {
public:
    explicit FdProxy(TempFile &t) : IOProxy(t.tmp(), Write), t_(t) {}
    const char *proxytype() const override { return "backtrace-fd"; }
    size_t write(const void *buf, size_t size) override
    {
        size_t n = pwrite(buf, size, m_pos);
        m_pos += int64_t(n);
        return n;
    }
    size_t pwrite(const void *buf, size_t size, int64_t offset) override
    {
        const char *p = static_cast<const char *>(buf);
        size_t done = 0;
        while (done < size && !t_.failed()) {
            if (cancelled()) {
                t_.fail(ECANCELED);
                break;
            }
            ssize_t k = ::pwrite(t_.fd(), p + done, size - done, offset + int64_t(done));
            if (k < 0 && errno == EINTR)
                continue;
            if (k <= 0) {
                t_.fail(k < 0 ? errno : EIO);
                break;
            }
            done += size_t(k);
        }
        return done;
    }
    size_t read(void *buf, size_t size) override
    {
        size_t n = pread(buf, size, m_pos);
        m_pos += int64_t(n);
        return n;
    }
    size_t pread(void *buf, size_t size, int64_t offset) override
    {
        char *p = static_cast<char *>(buf);
        size_t done = 0;
        while (done < size) {
            ssize_t k = ::pread(t_.fd(), p + done, size - done, offset + int64_t(done));
            if (k < 0 && errno == EINTR)
                continue;
            if (k <= 0)
                break;
            done += size_t(k);
        }
        return done;
    }
    size_t size() const override
    {
        struct stat st;
        return ::fstat(t_.fd(), &st) == 0 ? size_t(st.st_size) : 0;
    }

private:
    TempFile &t_;
};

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

// ---- colour labels --------------------------------------------------------

void put_be32(std::vector<unsigned char> &v, size_t at, uint32_t x)
{
    v[at] = (unsigned char)(x >> 24);
    v[at + 1] = (unsigned char)(x >> 16);
    v[at + 2] = (unsigned char)(x >> 8);
    v[at + 3] = (unsigned char)x;
}

// An ICC (version 2.1) display profile for linear values in the sRGB
// primaries: the sRGB profile's D50-adapted colourants with identity tone
// curves.  TIFF and JPEG have no gamma field of their own; this is how a
// viewer learns that the bytes are linear, not sRGB-encoded.
// An ICC profile (version 2.1, display class) of the sRGB primaries and
// white: with the identity curve for the linear bytes, or the sRGB curve
// (a 256-entry table) for --srgb.
std::vector<unsigned char> rgb_icc(bool srgb)
{
    struct tag { const char *sig; std::vector<unsigned char> data; };
    auto xyz = [](double X, double Y, double Z) {
        std::vector<unsigned char> d(20, 0);
        std::memcpy(d.data(), "XYZ ", 4);
        const double c[3] = {X, Y, Z};
        for (int k = 0; k < 3; k++) {
            int32_t f = (int32_t)(c[k] * 65536.0 + 0.5); // s15Fixed16
            put_be32(d, 8 + 4 * (size_t)k, (uint32_t)f);
        }
        return d;
    };
    std::vector<unsigned char> curve(12, 0); // curveType, 0 entries: identity
    std::memcpy(curve.data(), "curv", 4);
    if (srgb) { // the decoding curve: encoded value -> linear, sampled
        const uint32_t n = 256;
        put_be32(curve, 8, n);
        for (uint32_t k = 0; k < n; k++) {
            double e = k / double(n - 1);
            double l = e <= 0.04045 ? e / 12.92 : std::pow((e + 0.055) / 1.055, 2.4);
            uint16_t q = (uint16_t)(l * 65535.0 + 0.5);
            curve.push_back((unsigned char)(q >> 8));
            curve.push_back((unsigned char)q);
        }
    }
    const char *name = srgb ? "backtrace sRGB" : "backtrace linear sRGB primaries";
    std::vector<unsigned char> desc(12 + std::strlen(name) + 1 + 12 + 67, 0);
    std::memcpy(desc.data(), "desc", 4);
    put_be32(desc, 8, (uint32_t)std::strlen(name) + 1);
    std::memcpy(desc.data() + 12, name, std::strlen(name));
    std::vector<unsigned char> cprt(8 + 10, 0);
    std::memcpy(cprt.data(), "text", 4);
    std::memcpy(cprt.data() + 8, "no rights", 9);
    std::vector<tag> tags = {
        {"desc", desc}, {"cprt", cprt}, {"wtpt", xyz(0.9642, 1.0, 0.8249)},
        {"rXYZ", xyz(0.4361, 0.2225, 0.0139)}, {"gXYZ", xyz(0.3851, 0.7169, 0.0971)},
        {"bXYZ", xyz(0.1431, 0.0606, 0.7141)}, {"rTRC", curve}, {"gTRC", curve},
        {"bTRC", curve},
    };
    size_t off = 128 + 4 + 12 * tags.size();
    std::vector<unsigned char> icc(off, 0);
    put_be32(icc, 128, (uint32_t)tags.size());
    for (size_t k = 0; k < tags.size(); k++) {
        while (icc.size() % 4)
            icc.push_back(0);
        size_t at = icc.size();
        std::memcpy(icc.data() + 132 + 12 * k, tags[k].sig, 4);
        put_be32(icc, 132 + 12 * k + 4, (uint32_t)at);
        put_be32(icc, 132 + 12 * k + 8, (uint32_t)tags[k].data.size());
        icc.insert(icc.end(), tags[k].data.begin(), tags[k].data.end());
    }
    put_be32(icc, 0, (uint32_t)icc.size());
    put_be32(icc, 8, 0x02100000u);            // version 2.1
    std::memcpy(icc.data() + 12, "mntr", 4);  // display device
    std::memcpy(icc.data() + 16, "RGB ", 4);
    std::memcpy(icc.data() + 20, "XYZ ", 4);  // connection space
    std::memcpy(icc.data() + 36, "acsp", 4);
    put_be32(icc, 68, (uint32_t)(int32_t)(0.9642 * 65536.0 + 0.5)); // D50 illuminant
    put_be32(icc, 72, 65536u);
    put_be32(icc, 76, (uint32_t)(int32_t)(0.8249 * 65536.0 + 0.5));
    return icc;
}

// The sRGB transfer function of a linear value in [0, 1].
float srgb_encode(float v)
{
    v = v < 0.0f ? 0.0f : v > 1.0f ? 1.0f : v;
    return v <= 0.0031308f ? 12.92f * v : 1.055f * std::pow(v, 1.0f / 2.4f) - 0.055f;
}

// ---- writing ---------------------------------------------------------------

// The frame's linear value of channel c of pixel i, and its coverage: from
// the renderer's planes when it kept them, else from the 8-bit frame
// (value / 255) and the depth plane (covered where finite) or, with
// neither, from whether the pixel is black.
float lin_of(const bt_image_desc *d, size_t i, int c)
{
    return d->lin ? d->lin[3 * i + (size_t)c] : d->rgb[3 * i + (size_t)c] * (1.0f / 255.0f);
}

float alpha_of(const bt_image_desc *d, size_t i)
{
    if (d->alpha)
        return d->alpha[i];
    if (d->depth)
        return std::isfinite(d->depth[i]) ? 1.0f : 0.0f;
    return (d->rgb[3 * i] | d->rgb[3 * i + 1] | d->rgb[3 * i + 2]) ? 1.0f : 0.0f;
}

bool accepts_alpha(const char *path)
{
    const char *ext = extension_of(path);
    return strcasecmp(ext, ".png") == 0 || strcasecmp(ext, ".tif") == 0 ||
           strcasecmp(ext, ".tiff") == 0 || strcasecmp(ext, ".exr") == 0;
}

// The labels and metadata every file carries that its format can hold.
void describe(OIIO::ImageSpec &spec, const char *path, const bt_image_desc *d, bool exr)
{
    using namespace OIIO;
    spec.attribute("Software", "backtrace btclient");
    if (exr) {
        if (d->scene_flags && *d->scene_flags)
            spec.attribute("backtrace:scene", std::string("btclient ") + d->scene_flags);
        // the shading is linear in the sRGB (Rec. 709) primaries, white D65
        const float chroma[8] = {0.64f, 0.33f, 0.30f, 0.60f, 0.15f, 0.06f, 0.3127f, 0.3290f};
        spec.attribute("chromaticities", TypeDesc(TypeDesc::FLOAT, 8), chroma);
        spec.attribute("oiio:ColorSpace", "Linear");
        if (d->has_camera) {
            spec.attribute("worldToCamera", TypeMatrix44, d->world_to_camera);
            spec.attribute("worldToNDC", TypeMatrix44, d->world_to_ndc);
        }
        return;
    }
    const bool png = strcasecmp(extension_of(path), ".png") == 0;
    // OpenImageIO 2.4 writes a TIFF whose header points at its Exif
    // directory instead of the image's when it writes through an IOProxy
    // (as TempFile's writes go): no Exif then; nothing of ours is in it.
    const char *ext = extension_of(path);
    if (strcasecmp(ext, ".tif") == 0 || strcasecmp(ext, ".tiff") == 0)
        spec.attribute("tiff:write_exif", 0);
    spec.attribute("oiio:ColorSpace", d->srgb ? "sRGB" : "Linear");
    if (!png) { // PNG states linear values with gAMA 1.0, sRGB with its sRGB chunk
        std::vector<unsigned char> icc = rgb_icc(d->srgb);
        spec.attribute("ICCProfile", TypeDesc(TypeDesc::UINT8, (int)icc.size()), icc.data());
    }
}

// EXR: R, G, B, A as half (premultiplied, as OpenEXR has it), Z as float.
// 8-bit formats: R, G, B and with --alpha a straight A.
OIIO::ImageSpec make_spec(const char *path, const bt_image_desc *d, bool exr, bool with_a,
                          bool with_z)
{
    using namespace OIIO;
    const int nch = 3 + (with_a ? 1 : 0) + (with_z ? 1 : 0);
    ImageSpec spec(int(d->width), int(d->height), nch, exr ? TypeDesc::HALF : TypeDesc::UINT8);
    spec.channelnames = {"R", "G", "B"};
    if (with_a) {
        spec.channelnames.push_back("A");
        spec.alpha_channel = 3;
    }
    if (with_z) {
        spec.channelnames.push_back("Z");
        spec.z_channel = nch - 1;
        spec.channelformats.assign(size_t(nch), TypeDesc::HALF);
        spec.channelformats[size_t(nch - 1)] = TypeDesc::FLOAT;
    }
    if (!exr && with_a)
        spec.attribute("oiio:UnassociatedAlpha", 1); // the bytes below are straight
    describe(spec, path, d, exr);
    return spec;
}

// The pixels, one row at a time, so a 4K frame needs no second full-size
// copy: floats for an EXR (nch 4, or 5 with Z).
bool write_float_rows(OIIO::ImageOutput *out, const bt_image_desc *d, int nch)
{
    const uint32_t w = d->width, h = d->height;
    std::vector<float> row(size_t(w) * size_t(nch));
    for (uint32_t y = 0; y < h; y++) {
        for (uint32_t x = 0; x < w; x++) {
            size_t i = size_t(y) * w + x;
            float *px = &row[size_t(x) * nch];
            for (int c = 0; c < 3; c++)
                px[c] = lin_of(d, i, c);
            px[3] = alpha_of(d, i);
            if (nch > 4) // the background: far, but finite (image.h)
                px[4] = std::isfinite(d->depth[i]) ? d->depth[i] : BT_IMAGE_Z_BACKGROUND;
        }
        if (!out->write_scanline(int(y), 0, OIIO::TypeDesc::FLOAT, row.data()))
            return false;
    }
    return true;
}

// Bytes: the frame's own (today's) unless they carry a straight alpha or
// the sRGB curve, which come from the float planes.
bool write_byte_rows(OIIO::ImageOutput *out, const bt_image_desc *d, bool with_a)
{
    const uint32_t w = d->width, h = d->height;
    if (!with_a && !d->srgb)
        return out->write_image(OIIO::TypeDesc::UINT8, d->rgb);
    const int nch = with_a ? 4 : 3;
    std::vector<unsigned char> row(size_t(w) * size_t(nch));
    for (uint32_t y = 0; y < h; y++) {
        for (uint32_t x = 0; x < w; x++) {
            size_t i = size_t(y) * w + x;
            unsigned char *px = &row[size_t(x) * nch];
            float a = with_a ? alpha_of(d, i) : 1.0f;
            for (int c = 0; c < 3; c++) {
                float v = lin_of(d, i, c) / (a > 0.0f ? a : 1.0f); // straight colour
                v = d->srgb ? srgb_encode(v) : (v > 1.0f ? 1.0f : v);
                px[c] = (unsigned char)(v * 255.0f + 0.5f);
            }
            if (with_a)
                px[3] = (unsigned char)(a * 255.0f + 0.5f);
        }
        if (!out->write_scanline(int(y), 0, OIIO::TypeDesc::UINT8, row.data()))
            return false;
    }
    return true;
}

int write_image(const char *path, const bt_image_desc *d, char *err)
{
    using namespace OIIO;
    if (check_path(path, err) != 0)
        return -1;
    const uint32_t w = d->width, h = d->height;
    if (!d->rgb || w == 0 || h == 0 || w > INT32_MAX || h > INT32_MAX) {
        set_err(err, std::string(path) + ": no image to write (" + std::to_string(w) + "x" +
                         std::to_string(h) + ")");
        return -1;
    }
    const bool exr = kind_of(path) == Kind::Exr;
    if (d->with_alpha && !accepts_alpha(path)) {
        set_err(err, std::string(path) + ": " + extension_of(path) +
                         " cannot hold alpha: use .png, .tif or .exr");
        return -1;
    }
    const bool with_z = exr && d->depth;
    const bool with_a = exr || d->with_alpha;

    TempFile tmp;
    if (tmp.create(path, err) != 0)
        return -1;
    FdProxy io(tmp); // outlives out, which may still write on destruction
    auto out = ImageOutput::create(path);
    if (!out || !out->set_ioproxy(&io)) {
        set_err(err, std::string(path) + ": " +
                         one_line(out ? out->geterror() : OIIO::geterror()));
        return -1;
    }
    ImageSpec spec = make_spec(path, d, exr, with_a, with_z);
    if (!out->open(tmp.tmp(), spec)) {
        set_err(err, tmp.why(out->geterror()));
        return -1;
    }
    bool ok = exr ? write_float_rows(out.get(), d, spec.nchannels)
                  : write_byte_rows(out.get(), d, with_a);
    if (!ok || tmp.failed()) {
        set_err(err, tmp.why(out->geterror()));
        out->close();
        return -1;
    }
    if (!out->close() || tmp.failed()) {
        set_err(err, tmp.why(out->geterror()));
        return -1;
    }
    return tmp.commit(err);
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
    bt_image_desc d;
    std::memset(&d, 0, sizeof d);
    d.width = width;
    d.height = height;
    d.rgb = rgb;
    d.depth = depth;
    return bt_image_write_desc(path, &d, err);
}

extern "C" int bt_image_write_desc(const char *path, const bt_image_desc *d, char err[BT_ERR_LEN])
{
    try {
        return write_image(path, d, err);
    } catch (const std::bad_alloc &) {
        set_err(err, std::string(path ? path : "image") + ": out of memory");
    } catch (const std::exception &e) {
        set_err(err, std::string(path ? path : "image") + ": " + e.what());
    } catch (...) {
        set_err(err, std::string(path ? path : "image") + ": unexpected exception");
    }
    return -1;
}

// The animation grows in its temporary file, frame by frame, and replaces
// the file at path only when bt_anim_close has finished it.
struct bt_anim {
    std::string path;
    TempFile tmp;
    std::unique_ptr<FdProxy> io;                 // declared before out: outlives it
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
        // the temporary now, so a directory that is not there fails before
        // the first frame is rendered
        if (a->tmp.create(path, err) != 0)
            return nullptr;
        a->io = std::make_unique<FdProxy>(a->tmp);
        if (!a->out->set_ioproxy(a->io.get())) {
            set_err(err, a->path + ": " + one_line(a->out->geterror()));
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
        if (!a->out->open(a->tmp.tmp(), a->spec, mode) ||
            !a->out->write_image(TypeDesc::UINT8, rgb) || a->tmp.failed()) {
            set_err(err, a->tmp.why("frame " + std::to_string(a->frames) + ": " +
                                    a->out->geterror()));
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
    if (!a)
        return 0;
    int rc = -1;
    try {
        if (a->frames == 0)
            set_err(err, a->path + ": no frames were written");
        else if (!a->out->close() || a->tmp.failed())
            set_err(err, a->tmp.why(a->out->geterror()));
        else
            rc = a->tmp.commit(err);
    } catch (...) {
        set_err(err, a->path + ": unexpected exception closing the animation");
        rc = -1;
    }
    delete a; // removes the temporary unless committed
    return rc;
}

extern "C" void bt_anim_abort(bt_anim *a)
{
    try {
        delete a;
    } catch (...) {
    }
}

extern "C" void bt_image_set_cancel(const volatile sig_atomic_t *flag)
{
    g_cancel = flag;
}

extern "C" void bt_image_drop_temps(void)
{
    for (int i = 0; i < kSlots; i++)
        if (g_temp_used[i])
            (void)::unlink(g_temp[i]);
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
