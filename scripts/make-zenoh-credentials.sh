#!/usr/bin/env bash
# Makes the credentials the secure Zenoh deployment modes need (docs/hardening.md):
#   a test certificate authority (ca.pem, ca.key),
#   the daemon's server certificate (pourit-daemon.pem/.key; CN pourit-daemon, SAN localhost,
#     127.0.0.1 and any host names or addresses in POURIT_DAEMON_SANS, e.g. "DNS:robot1,IP:10.0.0.5"),
#   one client certificate per identity (CN = the name): camera, pose-estimator, robot, viewer and
#     any extra names given after the directory,
#   users.txt, the username/password dictionary (random passwords) for the usrpwd mode,
#   and for each client identity two ready Zenoh client configurations:
#     <name>-tls.json5 (mutual TLS) and <name>-usrpwd.json5 (username/password over TCP).
# Usage: scripts/make-zenoh-credentials.sh [DIR (default certs)] [extra client names...]
# Env: POURIT_TLS_ENDPOINT (default tls/127.0.0.1:7447), POURIT_TCP_ENDPOINT (default
#   tcp/127.0.0.1:7447), POURIT_CERT_DAYS (default 365).
# A test CA for a lab or CI: for a fleet, issue the certificates from your own PKI with the same
# common names. Needs openssl. Existing files in DIR are overwritten.
set -euo pipefail
dir="${1:-certs}"
shift || true
names=(camera pose-estimator robot viewer "$@")
days="${POURIT_CERT_DAYS:-365}"
tls_endpoint="${POURIT_TLS_ENDPOINT:-tls/127.0.0.1:7447}"
tcp_endpoint="${POURIT_TCP_ENDPOINT:-tcp/127.0.0.1:7447}"
command -v openssl >/dev/null || { echo "error: openssl not found (apt install openssl)" >&2; exit 2; }
for n in "${names[@]}"; do
  [[ "$n" =~ ^[A-Za-z0-9][A-Za-z0-9_-]*$ ]] || { echo "error: identity name '$n' must be letters, digits, '-' or '_'" >&2; exit 2; }
done
mkdir -p "$dir"
dir="$(cd "$dir" && pwd)"
umask 077
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

key "$dir/ca.key"
openssl req -x509 -new -key "$dir/ca.key" -sha256 -days "$days" -subj "/CN=pourit test CA" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
  -out "$dir/ca.pem" 2>/dev/null

# issue NAME SAN EXTENDED_KEY_USAGE
issue() {
  key "$dir/$1.key"
  openssl req -new -key "$dir/$1.key" -subj "/CN=$1" -out "$tmp/$1.csr" 2>/dev/null
  printf 'basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature,keyEncipherment\nextendedKeyUsage=%s\nsubjectAltName=%s\n' "$3" "$2" > "$tmp/$1.ext"
  openssl x509 -req -in "$tmp/$1.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial \
    -CAserial "$tmp/ca.srl" -days "$days" -sha256 -extfile "$tmp/$1.ext" -out "$dir/$1.pem" 2>/dev/null
}

sans="DNS:localhost,IP:127.0.0.1${POURIT_DAEMON_SANS:+,$POURIT_DAEMON_SANS}"
issue pourit-daemon "$sans" serverAuth,clientAuth
# The link-fault settings every client file carries (docs/fleet.md "Link faults").
retry='retry: { period_init_ms: 100, period_max_ms: 200, period_increase_factor: 2 }'
tx='tx: { lease: 1000, keep_alive: 4, queue: { size: { real_time: 1 } } }'
link_faults='  // Link faults (docs/fleet.md): a silent router is declared dead after 1 s (keep-alives every
  // 250 ms; Zenoh'"'"'s default is 10 s), its tokens are withdrawn, and reconnection is tried at once,
  // then every 100-200 ms (default 1 s doubling to 4 s). Every put carries its send time
  // (timestamping). One real-time batch per link: commands are dropped, not queued, when the link
  // stalls (only the newest command may act, docs/arm.md).
  timestamping: { enabled: true },'
: > "$dir/users.txt"
for n in "${names[@]}"; do
  issue "$n" "DNS:$n" clientAuth
  pw="$(openssl rand -hex 16)"
  echo "$n:$pw" >> "$dir/users.txt"
  cat > "$dir/$n-tls.json5" <<JSON
// Zenoh client configuration for identity "$n" (mutual TLS), made by make-zenoh-credentials.sh.
{
  mode: "client",
  connect: { endpoints: ["$tls_endpoint"], $retry },
  scouting: { multicast: { enabled: false } },
$link_faults
  transport: {
    unicast: { open_timeout: 2000 },
    link: {
      $tx,
      tls: {
        root_ca_certificate: "$dir/ca.pem",
        enable_mtls: true,
        connect_certificate: "$dir/$n.pem",
        connect_private_key: "$dir/$n.key",
        verify_name_on_connect: true,
      },
    },
  },
}
JSON
  cat > "$dir/$n-usrpwd.json5" <<JSON
// Zenoh client configuration for identity "$n" (username/password over TCP: authenticated, not
// encrypted), made by make-zenoh-credentials.sh.
{
  mode: "client",
  connect: { endpoints: ["$tcp_endpoint"], $retry },
  scouting: { multicast: { enabled: false } },
$link_faults
  transport: {
    unicast: { open_timeout: 2000 },
    link: { $tx },
    auth: { usrpwd: { user: "$n", password: "$pw" } },
  },
}
JSON
done
chmod 600 "$dir"/*.key "$dir/users.txt" "$dir"/*.json5
chmod 644 "$dir"/*.pem
echo "credentials for pourit-daemon and ${names[*]} in $dir (CA: $dir/ca.pem)"
