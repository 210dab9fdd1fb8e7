#pragma once
// An independent reference for tests: evaluates a glTF file straight from
// tinygltf with GLM, the naive way (upper_bound per channel, glm::mix /
// glm::slerp, the spec's Hermite formula, T * R * S, parent * local). It
// shares no code with posecast's import, clip builder or jobs.
#include <memory>
#include <string>
#include <vector>

#include <glm/glm.hpp>

namespace posecast::test {

class ReferenceEvaluator {
 public:
  // Loads a valid file (tests only; aborts the test on failure).
  explicit ReferenceEvaluator(const std::string& path);

  // Joint world matrices and skinning matrices of skin `skin` at time t of
  // animation `anim` (-1: rest pose), in skin.joints order. t is used as
  // given (no wrapping).
  std::vector<glm::mat4> world(int skin, int anim, float t) const;
  std::vector<glm::mat4> palette(int skin, int anim, float t) const;
  // Local matrices of the joints.
  std::vector<glm::mat4> local(int skin, int anim, float t) const;
  float duration(int anim) const;
  std::size_t joint_count(int skin) const;

 private:
  struct Impl;
  std::shared_ptr<Impl> impl_;
};

}  // namespace posecast::test
