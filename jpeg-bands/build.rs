//! Builds the partial JPEG decoder (`src/jpeg_bands.c`) against the
//! system's libjpeg-turbo (Debian's `libjpeg62-turbo-dev`).

fn main() {
    println!("cargo:rerun-if-changed=src/jpeg_bands.c");
    cc::Build::new()
        .file("src/jpeg_bands.c")
        .warnings(true)
        .compile("tl_jpeg_bands");
    println!("cargo:rustc-link-lib=jpeg");
}
