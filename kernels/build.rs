//! Build script: one name for the condition under which the fused CubeCL kernels are built.
//!
//! `cfg(fused_kernels)` holds with the `wgpu` feature and without `fusion` (burn's operation
//! fusion, whose streams the kernels do not join); code and tests gate on it instead of
//! spelling out the feature pair.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(fused_kernels)");
    let on = |feature: &str| std::env::var_os(format!("CARGO_FEATURE_{feature}")).is_some();
    if on("WGPU") && !on("FUSION") {
        println!("cargo::rustc-cfg=fused_kernels");
    }
}
