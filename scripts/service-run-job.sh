#!/usr/bin/env bash
# Upload a recording directory to a running service, run one job and print its sensor table as CSV —
# the HTTP API with nothing but curl and python3 (for JSON).
#   scripts/service-run-job.sh http://127.0.0.1:8000 "$ATCBIAS_KEY" path/to/recording [options-json]
# The directory holds sensors.json and the measurement files (truth.json is skipped).
set -euo pipefail
base=${1:?base URL}; key=${2:?API key}; dir=${3:?recording directory}; options=${4:-{\}}
auth=(-H "Authorization: Bearer $key")
json() { python3 -c "import json,sys; print(json.load(sys.stdin)$1)"; }

form=(-F "sensors=@$dir/sensors.json")
for f in "$dir"/*; do
  case "$(basename "$f")" in sensors.json|truth.json) ;; *) form+=(-F "files=@$f") ;; esac
done
rec=$(curl -sS --fail-with-body "${auth[@]}" "${form[@]}" "$base/recordings")
rid=$(json "['id']" <<<"$rec")
echo "recording $rid: $(json "['tables']" <<<"$rec")" >&2

job=$(curl -sS --fail-with-body "${auth[@]}" -H 'Content-Type: application/json' \
      -d "{\"recording_id\": \"$rid\", \"options\": $options}" "$base/jobs")
jid=$(json "['id']" <<<"$job")
while :; do
  job=$(curl -sS --fail-with-body "${auth[@]}" "$base/jobs/$jid")
  status=$(json "['status']" <<<"$job")
  echo "job $jid: $status $(json "['stage']" <<<"$job") $(json "['progress']" <<<"$job")" >&2
  case "$status" in succeeded) break ;; failed|cancelled) echo "$job" >&2; exit 1 ;; esac
  sleep 1
done
curl -sS --fail-with-body "${auth[@]}" "$base/jobs/$jid/sensors?format=csv"
