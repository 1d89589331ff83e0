// Shared by crowdrl's native CPU extensions (crowdrl/*/csrc/*.cpp): argument checks of the ops.
#pragma once

#include <ATen/core/Tensor.h>

namespace crowdrl {

// `t` is a contiguous CPU tensor of shape `shape` and dtype `type`; otherwise a TORCH_CHECK
// error that names the argument and what was expected.
inline void checkTensor(const at::Tensor& t, const char* name, at::IntArrayRef shape,
                        at::ScalarType type) {
  TORCH_CHECK(t.device().is_cpu() && t.is_contiguous(), name, " must be contiguous on CPU");
  TORCH_CHECK(t.sizes() == shape, name, " has shape ", t.sizes(), ", expected ", shape);
  TORCH_CHECK(t.scalar_type() == type, name, " has dtype ", t.scalar_type(), ", expected ",
              type);
}

}  // namespace crowdrl
