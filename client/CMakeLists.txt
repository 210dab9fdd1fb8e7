add_executable(posecast-client main.cpp asset_commands.cpp)
target_link_libraries(posecast-client PRIVATE posecast_anim CLI11::CLI11 fmt::fmt nlohmann_json::nlohmann_json)
