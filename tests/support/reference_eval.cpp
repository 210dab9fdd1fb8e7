#include "tests/support/reference_eval.h"

#include <algorithm>
#include <cstring>
#include <stdexcept>

#include <glm/gtc/quaternion.hpp>
#include <glm/gtc/type_ptr.hpp>
#include <glm/gtx/quaternion.hpp>
#include <tiny_gltf.h>

namespace posecast::test {

namespace {

bool no_images(tinygltf::Image*, const int, std::string*, std::string*, int, int, const unsigned char*, int, void*) {
  return true;
}

// Reads float accessor data (tests use well-formed files), converting
// normalized integer rotations as the spec says.
std::vector<float> floats(const tinygltf::Model& m, int index) {
  const auto& a = m.accessors[index];
  const auto& bv = m.bufferViews[a.bufferView];
  const auto& buf = m.buffers[bv.buffer].data;
  const int n = a.type == TINYGLTF_TYPE_SCALAR ? 1 : a.type == TINYGLTF_TYPE_VEC3 ? 3 : a.type == TINYGLTF_TYPE_VEC4 ? 4 : 16;
  const int cs = tinygltf::GetComponentSizeInBytes(a.componentType);
  const std::size_t stride = bv.byteStride ? bv.byteStride : std::size_t(n * cs);
  std::vector<float> out;
  for (std::size_t i = 0; i < a.count; ++i) {
    const unsigned char* p = buf.data() + bv.byteOffset + a.byteOffset + i * stride;
    for (int c = 0; c < n; ++c) {
      const unsigned char* q = p + c * cs;
      float v = 0;
      switch (a.componentType) {
        case TINYGLTF_COMPONENT_TYPE_FLOAT: std::memcpy(&v, q, 4); break;
        case TINYGLTF_COMPONENT_TYPE_BYTE: v = std::max(float(int8_t(*q)) / 127.0f, -1.0f); break;
        case TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE: v = float(*q) / 255.0f; break;
        case TINYGLTF_COMPONENT_TYPE_SHORT: { int16_t s; std::memcpy(&s, q, 2); v = std::max(s / 32767.0f, -1.0f); break; }
        case TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT: { uint16_t s; std::memcpy(&s, q, 2); v = s / 65535.0f; break; }
        default: throw std::runtime_error("reference: unsupported component type");
      }
      out.push_back(v);
    }
  }
  return out;
}

}  // namespace

struct ReferenceEvaluator::Impl {
  tinygltf::Model model;
  std::vector<int> parent;

  // Samples one channel's sampler at t, returning n floats.
  std::vector<float> sample(const tinygltf::AnimationSampler& s, int n, float t) const {
    const std::vector<float> times = floats(model, s.input);
    const std::vector<float> values = floats(model, s.output);
    const bool cubic = s.interpolation == "CUBICSPLINE";
    const int per = cubic ? 3 : 1;
    auto key = [&](std::size_t k, int element) {  // element: 0 in, 1 value, 2 out (cubic)
      const std::size_t e = cubic ? k * 3 + element : k;
      return std::vector<float>(values.begin() + e * n, values.begin() + (e + 1) * n);
    };
    const int value_el = cubic ? 1 : 0;
    (void)per;
    if (t <= times.front()) return key(0, value_el);
    if (t >= times.back()) return key(times.size() - 1, value_el);
    const std::size_t k1 = std::size_t(std::upper_bound(times.begin(), times.end(), t) - times.begin());
    const std::size_t k0 = k1 - 1;
    const float td = times[k1] - times[k0];
    const float u = (t - times[k0]) / td;
    if (s.interpolation == "STEP") return key(k0, 0);
    if (!cubic) {
      const auto a = key(k0, 0), b = key(k1, 0);
      if (n == 4) {
        const glm::quat qa(a[3], a[0], a[1], a[2]), qb(b[3], b[0], b[1], b[2]);
        const glm::quat q = glm::slerp(glm::normalize(qa), glm::normalize(qb), u);
        return {q.x, q.y, q.z, q.w};
      }
      std::vector<float> r(n);
      for (int i = 0; i < n; ++i) r[i] = glm::mix(a[i], b[i], u);
      return r;
    }
    // glTF spec, Appendix C: p(t) = (2t^3 - 3t^2 + 1) v_k + td (t^3 - 2t^2 + t) b_k
    //                             + (-2t^3 + 3t^2) v_k+1 + td (t^3 - t^2) a_k+1
    const auto vk = key(k0, 1), bk = key(k0, 2), ak1 = key(k1, 0), vk1 = key(k1, 1);
    const float u2 = u * u, u3 = u2 * u;
    std::vector<float> r(n);
    for (int i = 0; i < n; ++i)
      r[i] = (2 * u3 - 3 * u2 + 1) * vk[i] + td * (u3 - 2 * u2 + u) * bk[i] + (-2 * u3 + 3 * u2) * vk1[i] +
             td * (u3 - u2) * ak1[i];
    if (n == 4) {
      const float len = std::sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3]);
      for (float& v : r) v /= len;
    }
    return r;
  }

  glm::mat4 local(int node, int anim, float t) const {
    const tinygltf::Node& nd = model.nodes[node];
    if (nd.matrix.size() == 16) {
      glm::mat4 m;
      for (int i = 0; i < 16; ++i) glm::value_ptr(m)[i] = float(nd.matrix[i]);
      return m;
    }
    glm::vec3 T(0), S(1);
    glm::quat R(1, 0, 0, 0);
    if (nd.translation.size() == 3) T = glm::vec3(nd.translation[0], nd.translation[1], nd.translation[2]);
    if (nd.rotation.size() == 4) R = glm::quat(float(nd.rotation[3]), float(nd.rotation[0]), float(nd.rotation[1]), float(nd.rotation[2]));
    if (nd.scale.size() == 3) S = glm::vec3(nd.scale[0], nd.scale[1], nd.scale[2]);
    if (anim >= 0) {
      const auto& a = model.animations[anim];
      for (const auto& ch : a.channels) {
        if (ch.target_node != node) continue;
        const auto& s = a.samplers[ch.sampler];
        if (ch.target_path == "translation") { auto v = sample(s, 3, t); T = glm::vec3(v[0], v[1], v[2]); }
        if (ch.target_path == "scale") { auto v = sample(s, 3, t); S = glm::vec3(v[0], v[1], v[2]); }
        if (ch.target_path == "rotation") { auto v = sample(s, 4, t); R = glm::quat(v[3], v[0], v[1], v[2]); }
      }
    }
    return glm::translate(glm::mat4(1), T) * glm::mat4_cast(glm::normalize(R)) * glm::scale(glm::mat4(1), S);
  }

  glm::mat4 world(int node, int anim, float t) const {
    glm::mat4 m = local(node, anim, t);
    for (int p = parent[node]; p >= 0; p = parent[p]) m = local(p, anim, t) * m;
    return m;
  }
};

ReferenceEvaluator::ReferenceEvaluator(const std::string& path) : impl_(std::make_shared<Impl>()) {
  tinygltf::TinyGLTF loader;
  loader.SetImageLoader(no_images, nullptr);
  std::string err, warn;
  const bool binary = path.size() > 4 && path.substr(path.size() - 4) == ".glb";
  const bool ok = binary ? loader.LoadBinaryFromFile(&impl_->model, &err, &warn, path)
                         : loader.LoadASCIIFromFile(&impl_->model, &err, &warn, path);
  if (!ok) throw std::runtime_error("reference: cannot load " + path + ": " + err);
  impl_->parent.assign(impl_->model.nodes.size(), -1);
  for (std::size_t i = 0; i < impl_->model.nodes.size(); ++i)
    for (int c : impl_->model.nodes[i].children) impl_->parent[c] = int(i);
}

std::vector<glm::mat4> ReferenceEvaluator::world(int skin, int anim, float t) const {
  std::vector<glm::mat4> out;
  for (int j : impl_->model.skins[skin].joints) out.push_back(impl_->world(j, anim, t));
  return out;
}

std::vector<glm::mat4> ReferenceEvaluator::local(int skin, int anim, float t) const {
  std::vector<glm::mat4> out;
  for (int j : impl_->model.skins[skin].joints) out.push_back(impl_->local(j, anim, t));
  return out;
}

std::vector<glm::mat4> ReferenceEvaluator::palette(int skin, int anim, float t) const {
  const auto& sk = impl_->model.skins[skin];
  std::vector<glm::mat4> out = world(skin, anim, t);
  if (sk.inverseBindMatrices >= 0) {
    const std::vector<float> ibm = floats(impl_->model, sk.inverseBindMatrices);
    for (std::size_t j = 0; j < out.size(); ++j) out[j] = out[j] * glm::make_mat4(ibm.data() + 16 * j);
  }
  return out;
}

float ReferenceEvaluator::duration(int anim) const {
  float d = 0;
  for (const auto& s : impl_->model.animations[anim].samplers) d = std::max(d, floats(impl_->model, s.input).back());
  return d;
}

std::size_t ReferenceEvaluator::joint_count(int skin) const { return impl_->model.skins[skin].joints.size(); }

}  // namespace posecast::test
