# posecast_anim: maths, skeleton, clip, sampling, blending, model space, palette,
# decomposition, glTF import/export, capped file reads. No networking.
add_library(posecast_anim STATIC
  math.cpp simd_path.cpp clip_builder.cpp sampling.cpp blending.cpp mixer.cpp local_to_model.cpp palette.cpp pose.cpp
  root_motion.cpp clip_bounds.cpp file_read.cpp gltf_import.cpp gltf_export.cpp demo_avatar.cpp random_rig.cpp)
target_include_directories(posecast_anim PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(posecast_anim PUBLIC tl::expected PRIVATE TinyGLTF::TinyGLTF fmt::fmt)
if(POSECAST_SIMD_REF)
  target_compile_definitions(posecast_anim PUBLIC POSECAST_SIMD_REF=1)
endif()
target_compile_options(posecast_anim PRIVATE ${POSECAST_HOT_PATH_OPTIONS})
