// ATen ops whose scalar arguments tch's generated API fixes or drops.
// tch's C_tensor is a heap-allocated at::Tensor; results are returned the
// same way (ownership passes to Rust, which frees them through tch), or
// nullptr on an exception, with the message in `err` (length `cap`).
#include <ATen/ATen.h>
#include <cstring>
#include <exception>

extern "C" at::Tensor* chdmesh_leaky_relu(const at::Tensor* x, double slope, char* err, size_t cap) {
  try {
    return new at::Tensor(at::leaky_relu(*x, slope));
  } catch (const std::exception& e) {
    std::strncpy(err, e.what(), cap - 1);
    err[cap - 1] = 0;
    return nullptr;
  }
}
