# posecast_proto: the wire format, pure encode/decode. No sockets, no Asio.
add_library(posecast_proto STATIC wire.cpp framing.cpp handshake.cpp skeleton_message.cpp pose_frame.cpp
  quantize.cpp trs_q.cpp udp_datagram.cpp sequence_window.cpp frame_history.cpp udp_sender.cpp udp_receiver.cpp
  control.cpp describe.cpp)
target_include_directories(posecast_proto PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(posecast_proto PUBLIC posecast_anim tl::expected nlohmann_json::nlohmann_json)
target_compile_options(posecast_proto PRIVATE ${POSECAST_HOT_PATH_OPTIONS})
