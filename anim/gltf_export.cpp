#include <algorithm>
#include <cstring>
#include <sstream>

#include <tiny_gltf.h>

#include "anim/rig_document.h"

namespace posecast::anim {

std::vector<int> RigDocument::joint_nodes() const {
  std::vector<int> out;
  for (std::size_t i = 0; i < nodes.size(); ++i)
    if (nodes[i].joint) out.push_back(int(i));
  return out;
}

std::vector<Mat34> RigDocument::rest_world() const {
  std::vector<Mat34> world(nodes.size());
  for (std::size_t i = 0; i < nodes.size(); ++i) {
    const Mat34 local = matrix_from_transform(nodes[i].rest);
    world[i] = nodes[i].parent < 0 ? local : multiply(world[nodes[i].parent], local);
  }
  return world;
}

namespace {

// Appends typed arrays to one buffer, each view 4-byte aligned, and records
// accessors with the min/max the spec requires for POSITION and key times.
class GlbBuilder {
 public:
  explicit GlbBuilder(tinygltf::Model& m) : m_(m) { m_.buffers.emplace_back(); }

  int add(const void* data, std::size_t bytes, int target) {
    auto& buf = m_.buffers[0].data;
    while (buf.size() % 4) buf.push_back(0);
    tinygltf::BufferView view;
    view.buffer = 0;
    view.byteOffset = buf.size();
    view.byteLength = bytes;
    view.target = target;
    const auto* p = static_cast<const unsigned char*>(data);
    buf.insert(buf.end(), p, p + bytes);
    m_.bufferViews.push_back(view);
    return int(m_.bufferViews.size() - 1);
  }

  int accessor(const std::vector<float>& v, int type, int ncomp, bool min_max, int target = 0) {
    tinygltf::Accessor a;
    a.bufferView = add(v.data(), v.size() * sizeof(float), target);
    a.componentType = TINYGLTF_COMPONENT_TYPE_FLOAT;
    a.type = type;
    a.count = v.size() / std::size_t(ncomp);
    if (min_max) {
      a.minValues.assign(ncomp, 1e30);
      a.maxValues.assign(ncomp, -1e30);
      for (std::size_t i = 0; i < v.size(); ++i) {
        a.minValues[i % ncomp] = std::min<double>(a.minValues[i % ncomp], v[i]);
        a.maxValues[i % ncomp] = std::max<double>(a.maxValues[i % ncomp], v[i]);
      }
    }
    m_.accessors.push_back(a);
    return int(m_.accessors.size() - 1);
  }

  template <typename T>
  int int_accessor(const std::vector<T>& v, int component, int type, std::size_t count, int target) {
    tinygltf::Accessor a;
    a.bufferView = add(v.data(), v.size() * sizeof(T), target);
    a.componentType = component;
    a.type = type;
    a.count = count;
    m_.accessors.push_back(a);
    return int(m_.accessors.size() - 1);
  }

 private:
  tinygltf::Model& m_;
};

std::vector<double> as_doubles(std::initializer_list<float> v) { return {v.begin(), v.end()}; }

}  // namespace

std::vector<uint8_t> write_glb(const RigDocument& doc) {
  tinygltf::Model m;
  m.asset.version = "2.0";
  m.asset.generator = "posecast";
  GlbBuilder b(m);

  tinygltf::Scene scene;
  for (std::size_t i = 0; i < doc.nodes.size(); ++i) {
    const RigNode& rn = doc.nodes[i];
    tinygltf::Node n;
    n.name = rn.name;
    const Transform& t = rn.rest;
    if (t.translation.x != 0 || t.translation.y != 0 || t.translation.z != 0)
      n.translation = as_doubles({t.translation.x, t.translation.y, t.translation.z});
    if (t.rotation.x != 0 || t.rotation.y != 0 || t.rotation.z != 0 || t.rotation.w != 1)
      n.rotation = as_doubles({t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w});
    if (t.scale.x != 1 || t.scale.y != 1 || t.scale.z != 1) n.scale = as_doubles({t.scale.x, t.scale.y, t.scale.z});
    m.nodes.push_back(n);
    if (rn.parent < 0) scene.nodes.push_back(int(i));
    else m.nodes[rn.parent].children.push_back(int(i));
  }

  const std::vector<int> joints = doc.joint_nodes();
  const std::vector<Mat34> world = doc.rest_world();
  std::vector<float> ibm;
  for (int j : joints) {
    float cm[16];
    to_column_major(inverse_affine(world[j]), cm);
    ibm.insert(ibm.end(), cm, cm + 16);
  }
  tinygltf::Skin skin;
  skin.name = doc.skin_name;
  skin.joints = joints;
  skin.inverseBindMatrices = b.accessor(ibm, TINYGLTF_TYPE_MAT4, 16, false);
  int top = joints.front();
  while (doc.nodes[top].parent >= 0) top = doc.nodes[top].parent;
  skin.skeleton = top;
  m.skins.push_back(skin);

  if (!doc.mesh.positions.empty()) {
    std::vector<float> pos, wts;
    std::vector<uint16_t> jnt;
    for (std::size_t v = 0; v < doc.mesh.positions.size(); ++v) {
      pos.insert(pos.end(), {doc.mesh.positions[v].x, doc.mesh.positions[v].y, doc.mesh.positions[v].z});
      wts.insert(wts.end(), doc.mesh.weights[v].begin(), doc.mesh.weights[v].end());
      jnt.insert(jnt.end(), doc.mesh.joints[v].begin(), doc.mesh.joints[v].end());
    }
    tinygltf::Primitive prim;
    prim.mode = TINYGLTF_MODE_TRIANGLES;
    prim.attributes["POSITION"] = b.accessor(pos, TINYGLTF_TYPE_VEC3, 3, true, TINYGLTF_TARGET_ARRAY_BUFFER);
    prim.attributes["JOINTS_0"] = b.int_accessor(jnt, TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT, TINYGLTF_TYPE_VEC4,
                                                 doc.mesh.positions.size(), TINYGLTF_TARGET_ARRAY_BUFFER);
    prim.attributes["WEIGHTS_0"] = b.accessor(wts, TINYGLTF_TYPE_VEC4, 4, false, TINYGLTF_TARGET_ARRAY_BUFFER);
    prim.indices = b.int_accessor(doc.mesh.indices, TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT, TINYGLTF_TYPE_SCALAR,
                                  doc.mesh.indices.size(), TINYGLTF_TARGET_ELEMENT_ARRAY_BUFFER);
    tinygltf::Mesh mesh;
    mesh.name = doc.skin_name + "_body";
    mesh.primitives.push_back(prim);
    m.meshes.push_back(mesh);
    tinygltf::Node mesh_node;
    mesh_node.name = doc.skin_name + "_body";
    mesh_node.mesh = 0;
    mesh_node.skin = 0;
    m.nodes.push_back(mesh_node);
    scene.nodes.push_back(int(m.nodes.size() - 1));
  }

  for (const RigAnimation& ra : doc.animations) {
    tinygltf::Animation anim;
    anim.name = ra.name;
    for (const RigChannel& rc : ra.channels) {
      tinygltf::AnimationSampler s;
      s.input = b.accessor(rc.times, TINYGLTF_TYPE_SCALAR, 1, true);
      const bool rot = rc.path == RigPath::kRotation;
      s.output = b.accessor(rc.values, rot ? TINYGLTF_TYPE_VEC4 : TINYGLTF_TYPE_VEC3, rot ? 4 : 3, false);
      s.interpolation = to_string(rc.interpolation);
      anim.samplers.push_back(s);
      tinygltf::AnimationChannel c;
      c.sampler = int(anim.samplers.size() - 1);
      c.target_node = rc.node;
      c.target_path = rc.path == RigPath::kTranslation ? "translation" : rot ? "rotation" : "scale";
      anim.channels.push_back(c);
    }
    m.animations.push_back(anim);
  }
  m.buffers[0].data.resize((m.buffers[0].data.size() + 3) & ~std::size_t(3), 0);
  m.scenes.push_back(scene);
  m.defaultScene = 0;

  std::ostringstream out;
  tinygltf::TinyGLTF writer;
  writer.WriteGltfSceneToStream(&m, out, false, true);
  const std::string s = out.str();
  return {s.begin(), s.end()};
}

}  // namespace posecast::anim
