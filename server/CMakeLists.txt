# posecast_server: the server's components, linked by posecast-server and the tests.
add_library(posecast_server STATIC scene.cpp avatar_sim.cpp slot_pool.cpp avatar_list.cpp scene_editor.cpp import_cache.cpp pose_stream.cpp shared_frame.cpp tick_loop.cpp tick_workers.cpp thread_team.cpp lod_budget.cpp session.cpp subscription_set.cpp peer.cpp
  tcp_session.cpp ws_session.cpp http_server.cpp static_files.cpp avatar_files.cpp metrics.cpp
  session_registry.cpp control_handler.cpp listener.cpp server_app.cpp vmc_target.cpp vmc_output.cpp vmc_input.cpp live_pose.cpp
  log.cpp shared_data.cpp udp_channel.cpp nats_subjects.cpp nats_link.cpp nats_publisher.cpp nats_relay.cpp)
# Only this file needs the source path: a define on the whole target would make
# every object differ between checkouts.
set_source_files_properties(shared_data.cpp PROPERTIES COMPILE_DEFINITIONS POSECAST_SOURCE_DATA_DIR="${PROJECT_SOURCE_DIR}")
target_include_directories(posecast_server PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(posecast_server PUBLIC posecast_proto posecast_anim posecast_vmc posecast_netsim posecast_version Boost::headers
  Threads::Threads fmt::fmt nlohmann_json::nlohmann_json)
target_compile_definitions(posecast_server PUBLIC BOOST_ASIO_NO_DEPRECATED)
# libnats (Debian libnats-dev): the NATS publisher and relay (PROTOCOL.md §13).
find_package(PkgConfig REQUIRED)
pkg_check_modules(NATS REQUIRED IMPORTED_TARGET GLOBAL libnats)
target_link_libraries(posecast_server PRIVATE PkgConfig::NATS)

add_executable(posecast-server main.cpp)
target_link_libraries(posecast-server PRIVATE posecast_server CLI11::CLI11)
