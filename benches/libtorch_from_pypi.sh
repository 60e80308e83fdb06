#!/usr/bin/env bash
# Makes a CPU libtorch 2.9.0 (the version burn 0.22's `tch` backend links) out of PyPI's torch
# wheel, for machines that reach PyPI but not download.pytorch.org. Where that site is reachable,
# its `libtorch-cxx11-abi-shared-with-deps-2.9.0+cpu.zip` is the simpler way.
#
#   benches/libtorch_from_pypi.sh DIR
#   export LIBTORCH=DIR LD_LIBRARY_PATH=DIR/lib
#   cargo bench --features tch --bench world_model
#
# PyPI's wheel is a CUDA build. Its CPU library links two CUDA runtime libraries (the profiler's),
# which come from their own small wheels into DIR/lib; the CUDA half is left out, and libtorch.so,
# which in the CPU distribution only pulls in libtorch_cpu.so, is an empty stand-in for it.
set -euo pipefail
dir=$(realpath -m "${1:?usage: $0 DIR}")
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mkdir -p "$dir/lib"

python3 -m pip download --quiet --no-deps torch==2.9.0 -d "$work"
python3 -m pip install --quiet --no-deps --target "$work/cuda" \
  nvidia-cuda-runtime-cu12==12.8.90 nvidia-cuda-cupti-cu12==12.8.90
(cd "$work" && python3 -m zipfile -e torch-2.9.0-*.whl unpacked)

rm -rf "$dir/include"
mv "$work/unpacked/torch/include" "$dir/include"
for lib in libc10.so libtorch_cpu.so libgomp.so.1 libshm.so; do
  mv "$work/unpacked/torch/lib/$lib" "$dir/lib/"
done
cp "$work"/cuda/nvidia/cuda_runtime/lib/libcudart.so.12 "$work"/cuda/nvidia/cuda_cupti/lib/libcupti.so.12 "$dir/lib/"
echo > "$work/empty.c"
cc -shared -fPIC -o "$dir/lib/libtorch.so" "$work/empty.c"
echo 2.9.0 > "$dir/build-version"
echo "libtorch 2.9.0 (CPU) in $dir: export LIBTORCH=$dir LD_LIBRARY_PATH=$dir/lib"
