#!/usr/bin/env bash
# Seeds the fuzz corpora from the shared data (kept out of the repository): the PLUS
# configs, a sequence's header with a few frames, volumes written by echo3d, and the
# transfer-function presets. Run from this folder; then `cargo fuzz run TARGET corpus/TARGET`.
set -euo pipefail
data=${ECHO3D_DATA:-../../shared/data}
mkdir -p corpus/{metaimage,nrrd,sequence,plus_config,transfer_function,arm_protocol,session}
cp "$data"/plus/*.xml corpus/plus_config/
for f in "$data"/plus/*.igs.mha; do head -c 65536 "$f" > "corpus/sequence/$(basename "$f").head"; done
for f in "$data"/plus/ref/*.mha; do head -c 65536 "$f" > "corpus/metaimage/$(basename "$f").head"; done
cp ../assets/tf/*.json corpus/transfer_function/
printf '$S,1,1000,2048,2048,2048*00\r\n$I,ECHO3D-VARM,0.1.0,3,12*00\r\n$E,1,bad*00\r\n' > corpus/arm_protocol/lines
printf 'NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n\n12345678' > corpus/nrrd/raw.nrrd
# A short recording of the simulated rig (needs a built echo3d).
if command -v ../target/release/echo3d >/dev/null 2>&1; then
  rm -f corpus/session/sim.mcap
  ../target/release/echo3d acquire --source sim --frames 5 --width 32 --height 32 --spacing 4 --record corpus/session/sim.mcap >/dev/null
fi
