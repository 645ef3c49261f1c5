//! Empty on purpose: this crate exists for its build script, which tells cargo to
//! link Debian's static glslang and SPIRV-Tools archives. Debian's shaderc leaves
//! those symbols undefined, and only a dependency's build script can add link
//! libraries to another build script (vknerf's `build.rs` uses shaderc).
