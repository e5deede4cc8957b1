#!/usr/bin/env bash
# Regenerates docs/figures/*.svg: the tracking error of each law on each preset, from
# lockstep in-process recordings (deterministic: the same figures on every machine).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p controller --bins --example plot_errors
c=./target/release/controller
plot=./target/release/examples/plot_errors
rec=$(mktemp -d)
trap 'rm -rf "$rec"' EXIT
$c --law tdc --record "$rec/p_tdc.csv" >/dev/null
$c --law tdcge --record "$rec/p_ge50.csv" >/dev/null
$c --law tdcge --set controller.joint.0.k_ge_per_s=100 --record "$rec/p_ge100.csv" >/dev/null
for law in tdc tdcsa tdcge; do $c --preset jtm10 --law $law --record "$rec/j_$law.csv" >/dev/null; done
for law in tdc tdcge; do $c --preset faraman-at2 --law $law --record "$rec/f_$law.csv" >/dev/null; done
mkdir -p docs/figures
$plot docs/figures/pendulum-errors.svg --unit deg --from 1 \
    --title "1-DOF arm (section 3.2): tracking error, Coulomb friction 5 N·m" \
    TDC="$rec/p_tdc.csv" "TDCGE K_GE=50"="$rec/p_ge50.csv" "TDCGE K_GE=100"="$rec/p_ge100.csv"
$plot docs/figures/jtm10-errors.svg --unit mm \
    --title "JTM10 linear motor (section 4.1, cf. Fig. 8): tracking error" \
    TDC="$rec/j_tdc.csv" TDCSA="$rec/j_tdcsa.csv" TDCGE="$rec/j_tdcge.csv"
for j in waist shoulder elbow; do
    $plot "docs/figures/faraman-$j-errors.svg" --unit deg --from 1 --joint "$j" \
        --title "3-DOF arm (section 4.2, cf. Fig. 10): $j tracking error" \
        TDC="$rec/f_tdc.csv" TDCGE="$rec/f_tdcge.csv"
done
ls -la docs/figures
