add_executable(bench_anim anim_bench.cpp)
target_include_directories(bench_anim PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(bench_anim PRIVATE posecast_anim glm::glm benchmark::benchmark)

add_executable(bench_proto proto_bench.cpp)
target_include_directories(bench_proto PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(bench_proto PRIVATE posecast_proto posecast_anim glm::glm benchmark::benchmark)
