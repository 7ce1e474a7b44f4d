// Records which Python pyo3 links against (so uga installs ale-py for that interpreter) and
// adds an rpath to its shared library so the binary and tests run without LD_LIBRARY_PATH.
fn main() {
    let cfg = pyo3_build_config::get();
    let exe = cfg.executable().map(|s| s.to_string()).unwrap_or_else(|| "python3".to_string());
    println!("cargo:rustc-env=UGA_PYTHON={exe}");
    if let Some(dir) = cfg.lib_dir() {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
}
