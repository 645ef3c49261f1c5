fn main() {
    let dir =
        std::env::var("GLSLANG_LIB_DIR").unwrap_or_else(|_| "/usr/lib/x86_64-linux-gnu".into());
    println!("cargo:rerun-if-env-changed=GLSLANG_LIB_DIR");
    if !std::path::Path::new(&dir).join("libglslang.a").exists() {
        println!("cargo:warning=libglslang.a not found in {dir}: run tools/setup.sh (glslang-dev, spirv-tools, libshaderc-dev) or set GLSLANG_LIB_DIR");
        return;
    }
    println!("cargo:rustc-link-search=native={dir}");
    for lib in [
        "glslang",
        "MachineIndependent",
        "OSDependent",
        "GenericCodeGen",
        "OGLCompiler",
        "HLSL",
        "SPIRV",
        "SPIRV-Tools-opt",
        "SPIRV-Tools",
        "glslang-default-resource-limits",
    ] {
        println!("cargo:rustc-link-lib=static={lib}");
    }
    println!("cargo:rustc-link-lib=dylib=stdc++");
}
