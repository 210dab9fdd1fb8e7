# posecast_client_lib: connection, stream decoding, checks and renderers, shared by
# posecast-client, the server tests and the load test.
add_library(posecast_client_lib STATIC client_error.cpp backoff.cpp connection.cpp stream_decoder.cpp stream_verifier.cpp local_reference.cpp
  jitter_buffer.cpp playout_check.cpp udp_playback.cpp projection.cpp pose_drawing.cpp ascii_renderer.cpp png_renderer.cpp)
target_include_directories(posecast_client_lib PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(posecast_client_lib PUBLIC posecast_proto posecast_anim posecast_netsim Boost::headers fmt::fmt
  nlohmann_json::nlohmann_json PRIVATE PkgConfig::STB)
target_compile_definitions(posecast_client_lib PUBLIC BOOST_ASIO_NO_DEPRECATED)

add_executable(posecast-client main.cpp asset_commands.cpp stream_commands.cpp udp_verify.cpp vmc_commands.cpp
  control_commands.cpp)
target_link_libraries(posecast-client PRIVATE posecast_client_lib posecast_anim posecast_vmc posecast_version CLI11::CLI11
  fmt::fmt nlohmann_json::nlohmann_json)
