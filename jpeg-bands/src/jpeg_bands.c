/*
 * Partial JPEG decoding for tetherlab's tracker (jpeg-bands, used by tetherlab src/vision/bands.rs): rows
 * [y0, y1) of a few bands, in a column range only, through libjpeg-turbo's
 * libjpeg API (jpeg_crop_scanline, jpeg_skip_scanlines). Rows above a band
 * are entropy-decoded but not transformed; rows below the last band are not
 * touched at all; columns outside the range are neither transformed nor
 * colour-converted. TurboJPEG 2.1 (Debian 12) has no partial decode; its
 * 3.0 API does, but is not packaged there.
 *
 * Errors longjmp back here (libjpeg's convention) and come back as text.
 */
#include <setjmp.h>
#include <stdio.h>
#include <string.h>
#include <jpeglib.h>

typedef struct {
    int y0;
    int y1;
} tl_band;

struct tl_error {
    struct jpeg_error_mgr mgr;
    jmp_buf jump;
    int warnings;
};

static void tl_error_exit(j_common_ptr cinfo) {
    struct tl_error *e = (struct tl_error *)cinfo->err;
    longjmp(e->jump, 1);
}

static void tl_emit_message(j_common_ptr cinfo, int level) {
    struct tl_error *e = (struct tl_error *)cinfo->err;
    if (level < 0) e->warnings++;
}

/*
 * Decodes `bands` (sorted by y0, not overlapping, inside the image) of
 * `jpeg`, columns [*x, *x + *w) widened by libjpeg to iMCU boundaries (the
 * columns decoded come back in *x, *w), as BGR rows stacked band after band
 * into `out` with a stride of `stride` bytes (at least 3 * *w after
 * widening: the caller passes the image's width times 3). Returns 0, or -1
 * with libjpeg's message in `err`. *warnings counts libjpeg's warnings
 * (corrupt data it decoded anyway).
 */
int tl_jpeg_decode_bands(const unsigned char *jpeg, unsigned long len, int *x, int *w,
                         const tl_band *bands, int nbands, unsigned char *out,
                         unsigned long stride, int *warnings, char *err, int errlen) {
    struct jpeg_decompress_struct cinfo;
    struct tl_error e;
    memset(&cinfo, 0, sizeof cinfo);
    cinfo.err = jpeg_std_error(&e.mgr);
    e.mgr.error_exit = tl_error_exit;
    e.mgr.emit_message = tl_emit_message;
    e.warnings = 0;
    if (setjmp(e.jump)) {
        if (err && errlen > 0) {
            char msg[JMSG_LENGTH_MAX];
            (*cinfo.err->format_message)((j_common_ptr)&cinfo, msg);
            snprintf(err, (size_t)errlen, "%s", msg);
        }
        jpeg_destroy_decompress(&cinfo);
        return -1;
    }
    jpeg_create_decompress(&cinfo);
    jpeg_mem_src(&cinfo, jpeg, len);
    jpeg_read_header(&cinfo, TRUE);
    cinfo.out_color_space = JCS_EXT_BGR;
    jpeg_start_decompress(&cinfo);
    JDIMENSION xoff = (JDIMENSION)*x, width = (JDIMENSION)*w;
    if (xoff != 0 || width != cinfo.output_width) jpeg_crop_scanline(&cinfo, &xoff, &width);
    *x = (int)xoff;
    *w = (int)width;
    if (3ul * width > stride) {
        if (err && errlen > 0) snprintf(err, (size_t)errlen, "a crop of %u columns does not fit rows of %lu bytes", (unsigned)width, stride);
        jpeg_abort_decompress(&cinfo);
        jpeg_destroy_decompress(&cinfo);
        return -1;
    }
    unsigned char *row = out;
    for (int b = 0; b < nbands; b++) {
        JDIMENSION y0 = (JDIMENSION)bands[b].y0, y1 = (JDIMENSION)bands[b].y1;
        if (y1 > cinfo.output_height) y1 = cinfo.output_height;
        if (y0 > cinfo.output_scanline) jpeg_skip_scanlines(&cinfo, y0 - cinfo.output_scanline);
        while (cinfo.output_scanline < y1) {
            JSAMPROW rows[1] = {row};
            jpeg_read_scanlines(&cinfo, rows, 1);
            row += stride;
        }
    }
    *warnings = e.warnings;
    /* The rows below the last band are never decoded. */
    jpeg_abort_decompress(&cinfo);
    jpeg_destroy_decompress(&cinfo);
    return 0;
}
