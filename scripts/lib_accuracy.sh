# Shell helpers shared by the accuracy scripts (scripts/accuracy_*.sh). Source
# it after setting $out (the output folder).

timed() { # name command... : runs it, appends "name wall_s rc" to $out/times.txt
  local name=$1; shift
  local t0 t1 rc
  t0=$(date +%s.%N)
  "$@"; rc=$?
  t1=$(date +%s.%N)
  printf '%s %.1f %d\n' "$name" "$(echo "$t1 - $t0" | bc)" "$rc" >> "$out/times.txt"
  return $rc
}
