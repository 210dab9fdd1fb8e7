add_executable(bench_anim anim_bench.cpp)
target_include_directories(bench_anim PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(bench_anim PRIVATE posecast_anim glm::glm benchmark::benchmark)

add_executable(bench_blend blend_bench.cpp)
target_include_directories(bench_blend PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(bench_blend PRIVATE posecast_anim glm::glm benchmark::benchmark)

add_executable(bench_proto proto_bench.cpp)
target_include_directories(bench_proto PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(bench_proto PRIVATE posecast_proto posecast_anim glm::glm benchmark::benchmark)

# posecast-loadtest: the load test (orchestrator + client fleet process).
add_executable(posecast-loadtest loadtest/loadtest_main.cpp loadtest/child_process.cpp loadtest/client_fleet.cpp
               loadtest/cpu_usage.cpp loadtest/bare_server.cpp)
target_include_directories(posecast-loadtest PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(posecast-loadtest PRIVATE posecast_server posecast_client_lib posecast_proto posecast_version CLI11::CLI11 fmt::fmt
  Threads::Threads)
add_dependencies(posecast-loadtest posecast-server)

add_executable(bench_tick tick_bench.cpp)
target_include_directories(bench_tick PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(bench_tick PRIVATE posecast_server glm::glm benchmark::benchmark)

add_executable(bench_vmc vmc_bench.cpp)
target_include_directories(bench_vmc PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(bench_vmc PRIVATE posecast_server posecast_vmc benchmark::benchmark)

# bench_nats: latency through publisher -> nats-server -> edge against a direct client.
add_executable(bench_nats nats_bench.cpp)
target_include_directories(bench_nats PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(bench_nats PRIVATE posecast_server posecast_client_lib fmt::fmt Threads::Threads)

add_executable(bench_root_motion root_motion_bench.cpp)
target_include_directories(bench_root_motion PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(bench_root_motion PRIVATE posecast_anim benchmark::benchmark)
