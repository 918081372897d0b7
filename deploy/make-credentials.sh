#!/usr/bin/env bash
# Makes the secure zenoh profile of an lfd deployment: a deployment certificate authority and
# TLS certificates (mutual authentication), user/password credentials for each role, and a
# router configuration that authenticates every session and enforces access-control rules
# (deploy/DEPLOY.md, "Authentication and access control").
#
#   deploy/make-credentials.sh [--key-prefix P] [--router ENDPOINT] [--san NAME|IP]...
#                              [--connect-timeout-ms N] [--names ROLE=NAME[,NAME...]]...
#                              [--install-dir DIR] [--rotate] OUT_DIR
#
# --router tls/HOST:PORT (default tls/127.0.0.1:7447): the router listens there, the clients
# connect there, over TLS with mutual authentication. HOST (an IP address or a DNS name) is
# in the router's certificate; --san adds another address or name it is reached by
# (repeatable). --router tcp/HOST:PORT (or unixsock-stream/PATH) makes the plain profile of
# before: user/password over unencrypted TCP, no certificates.
#
# Writes into OUT_DIR (created with mode 0700; every file mode 0600):
#   dictionary.txt      user:password, one line per role (read by the router only)
#   router.json5        `lfd router --zenoh-config`: listens on ENDPOINT, checks the dictionary,
#                       access control with default_permission "deny"
#   ROLE.json5          a client configuration per role (robot, controller, vision, learner,
#                       supervisor, tools): connects to ENDPOINT with the role's user/password
# and, with TLS:
#   ca.crt, ca.key      the deployment CA (EC P-256, 10 years); ca.key signs, it stays here
#   router.crt, .key    the router's certificate (subjectAltName HOST and --san), 825 days
#   ROLE.crt, ROLE.key  each role's client certificate (CN = the role), 825 days
# The .json5 files name these files by their absolute paths in OUT_DIR, or in DIR with
# --install-dir DIR (where the files will be on the machines): copy the files a machine needs
# to that path there.
#
# Each role may publish `health/NAME` and hold the liveliness token `alive/NAME` only for its
# own services' names (their --name): robot=sim, controller=expert,policy, vision=vision,
# learner=learner, tools=recorder, supervisor=lfd-run (the health of `lfd run`). --names
# ROLE=NAME,... replaces a role's list (e.g. --names robot=panda for a driver named `panda`;
# --names supervisor= for none).
# With TLS, the router also requires a session's certificate to be its user's role's (CN).
#
# Idempotent: an existing dictionary.txt keeps its passwords (missing roles are added), the
# existing CA and certificates are kept (a certificate is made again only if it is missing,
# not signed by the CA, expires within 30 days or, the router's, names other addresses); the
# .json5 files are written again (so a new --key-prefix, --router or --san takes effect).
# --rotate draws new passwords and makes a new CA and new certificates for every role.
# Passwords: 24 random bytes from /dev/urandom, hex.
set -euo pipefail

ROLES=(robot controller vision learner supervisor tools)
prefix=lfd
router=tls/127.0.0.1:7447
sans=()
install=
timeout_ms=30000
rotate=0
out=
# role -> the names of its services (space-separated).
declare -A names=([robot]="sim" [controller]="expert policy" [vision]="vision"
    [learner]="learner" [supervisor]="lfd-run" [tools]="recorder")

usage() {
    sed -n '2,43p' "$0" | sed 's/^# \{0,1\}//'
    exit "${1:-0}"
}

die() {
    echo "make-credentials.sh: $*" >&2
    exit 2
}

while [ $# -gt 0 ]; do
    case "$1" in
    --key-prefix) [ $# -ge 2 ] || die "--key-prefix needs a value"; prefix=$2; shift 2 ;;
    --router) [ $# -ge 2 ] || die "--router needs a value"; router=$2; shift 2 ;;
    --install-dir) [ $# -ge 2 ] || die "--install-dir needs a directory"; install=$2; shift 2 ;;
    --san) [ $# -ge 2 ] || die "--san needs an IP address or a DNS name"; sans+=("$2"); shift 2 ;;
    --connect-timeout-ms) [ $# -ge 2 ] || die "--connect-timeout-ms needs a value"; timeout_ms=$2; shift 2 ;;
    --names)
        [ $# -ge 2 ] || die "--names needs ROLE=NAME[,NAME...]"
        [[ "$2" == *=* ]] || die "--names '$2': give ROLE=NAME[,NAME...]"
        role=${2%%=*}
        [[ " ${ROLES[*]} " == *" $role "* ]] || die "--names '$2': unknown role '$role' (roles: ${ROLES[*]})"
        list=${2#*=}
        names[$role]=""
        IFS=, read -r -a given <<<"$list"
        for n in "${given[@]}"; do
            [[ "$n" =~ ^[A-Za-z0-9_.-]{1,64}$ ]] ||
                die "--names '$2': name '$n' must have 1 to 64 letters, digits, '_', '-' or '.'"
            names[$role]+="${names[$role]:+ }$n"
        done
        shift 2
        ;;
    --rotate) rotate=1; shift ;;
    -h | --help) usage 0 ;;
    -*) die "unknown option $1 (see --help)" ;;
    *) [ -z "$out" ] || die "one OUT_DIR only (got $out and $1)"; out=$1; shift ;;
    esac
done
[ -n "$out" ] || die "give the output directory (see --help)"

# The key prefix: one or more `/`-separated names of letters, digits, `_`, `-`, `.` (as lfd's
# --key-prefix); the rules name it literally.
IFS=/ read -r -a parts <<<"$prefix"
{ [ -n "$prefix" ] && [ "${prefix: -1}" != / ]; } || die "--key-prefix '$prefix': give one or more /-separated names"
for p in "${parts[@]}"; do
    [[ "$p" =~ ^[A-Za-z0-9_.-]{1,64}$ ]] ||
        die "--key-prefix '$prefix': part '$p' must have 1 to 64 letters, digits, '_', '-' or '.'"
done
[[ "$router" =~ ^(tls|tcp|unixsock-stream)/[^\"\\[:space:]]+$ ]] ||
    die "--router '$router': give a zenoh endpoint such as tls/10.0.0.1:7447"
tls=0
[[ "$router" == tls/* ]] && tls=1
[ "$tls" = 1 ] || [ ${#sans[@]} = 0 ] || die "--san is for a tls/ router endpoint (got --router $router)"
[[ "$timeout_ms" =~ ^[0-9]+$ ]] || die "--connect-timeout-ms '$timeout_ms': give milliseconds"
[ -z "$install" ] || [[ "$install" =~ ^/[^\"\\[:space:]]*$ ]] ||
    die "--install-dir '$install': give an absolute path without spaces, quotes or backslashes"

# san_entry VALUE: openssl's subjectAltName entry for an address (`IP:...`) or a DNS name
# (`DNS:...`); fails for anything else.
san_entry() {
    local v=$1 o
    if [[ "$v" =~ ^[0-9]{1,3}(\.[0-9]{1,3}){3}$ ]]; then
        IFS=. read -r -a o <<<"$v"
        [ "${o[0]}" -le 255 ] && [ "${o[1]}" -le 255 ] && [ "${o[2]}" -le 255 ] && [ "${o[3]}" -le 255 ] ||
            return 1
        printf 'IP:%s' "$v"
    elif [[ "$v" == *:* && "$v" =~ ^[0-9A-Fa-f:.]+$ ]]; then
        printf 'IP:%s' "$v"
    elif [[ "$v" =~ ^[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$ ]]; then
        printf 'DNS:%s' "$v"
    else
        return 1
    fi
}

# With TLS: the router's certificate names the host of tls/HOST:PORT (HOST, [IPv6]) and --san.
san=
if [ "$tls" = 1 ]; then
    addr=${router#tls/}
    addr=${addr%%[?#]*}
    if [[ "$addr" =~ ^\[([0-9A-Fa-f:.]+)\]:[0-9]{1,5}$ ]] || [[ "$addr" =~ ^([^:]+):[0-9]{1,5}$ ]]; then
        host=${BASH_REMATCH[1]}
    else
        die "--router '$router': give tls/HOST:PORT (HOST an IP address, [an IPv6 address] or a DNS name)"
    fi
    case "$host" in
    0.0.0.0 | :: | 0:0:0:0:0:0:0:0)
        die "--router '$router': the clients connect to ENDPOINT and the router's certificate names its host: give the address (or name) they reach, not a wildcard" ;;
    esac
    for v in "$host" "${sans[@]}"; do
        e=$(san_entry "$v") || die "--san/--router: '$v' is neither an IP address nor a DNS name"
        [[ ",$san," == *",$e,"* ]] || san+="${san:+,}$e"
    done
    command -v openssl >/dev/null || die "openssl is needed for the TLS certificates (apt install openssl), or give a tcp/ --router for the plain profile"
fi

umask 077
mkdir -p "$out"
chmod 700 "$out"
out=$(cd "$out" && pwd)
dict=$out/dictionary.txt
# Where the files will be on the machines: the paths the .json5 files name.
at=${install:-$out}
at=${at%/}

password() {
    od -An -tx1 -N24 /dev/urandom | tr -d ' \n'
}

# role -> password, from the existing dictionary unless --rotate.
declare -A pass=()
if [ -f "$dict" ] && [ "$rotate" = 0 ]; then
    n=0
    while IFS= read -r line || [ -n "$line" ]; do
        n=$((n + 1))
        [ -n "$line" ] || continue
        user=${line%%:*}
        { [ "$user" != "$line" ] && [ -n "$user" ] && [ -n "${line#*:}" ]; } ||
            die "$dict:$n: expected user:password"
        pass[$user]=${line#*:}
    done <"$dict"
fi
for r in "${ROLES[@]}"; do
    [ -n "${pass[$r]:-}" ] || pass[$r]=$(password)
done

write() { # write FILE: stdin to FILE, mode 0600, replaced atomically
    local tmp
    tmp=$(mktemp "$1.XXXXXX")
    cat >"$tmp"
    chmod 600 "$tmp"
    mv -f "$tmp" "$1"
}

for r in "${ROLES[@]}"; do
    printf '%s:%s\n' "$r" "${pass[$r]}"
done | write "$dict"

# The TLS files: the deployment CA, the router's certificate, one client certificate per role.
if [ "$tls" = 1 ]; then
    work=$(mktemp -d "$out/.tls.XXXXXX")
    trap 'rm -rf "$work"' EXIT
    cat >"$work/openssl.cnf" <<EOF
[req]
distinguished_name = dn
prompt = no
[dn]
CN = unused
[ca]
basicConstraints = critical, CA:TRUE, pathlen:0
keyUsage = critical, keyCertSign, cRLSign
subjectKeyIdentifier = hash
[server]
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature
extendedKeyUsage = serverAuth
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid
subjectAltName = $san
[client]
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature
extendedKeyUsage = clientAuth
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid
EOF
    ossl() { # ossl WHAT ARGS...: openssl ARGS, or die naming WHAT with openssl's message
        local what=$1 msg
        shift
        msg=$(openssl "$@" 2>&1) || die "openssl failed $what: $msg"
    }
    newkey() { # newkey FILE: an EC P-256 private key (PKCS#8 PEM)
        ossl "making the key $1" genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1"
    }
    serial() {
        printf '0x7%s' "$(od -An -tx1 -N15 /dev/urandom | tr -d ' \n')"
    }
    same_key() { # same_key CRT KEY: the certificate is of this key
        local a b
        a=$(openssl x509 -in "$1" -noout -pubkey 2>/dev/null) || return 1
        b=$(openssl pkey -in "$2" -pubout 2>/dev/null) || return 1
        [ "$a" = "$b" ]
    }
    month=2592000
    if [ "$rotate" = 1 ] || { [ ! -e "$out/ca.crt" ] && [ ! -e "$out/ca.key" ]; }; then
        newkey "$work/ca.key"
        ossl "making the CA certificate" req -x509 -new -config "$work/openssl.cnf" \
            -extensions ca -key "$work/ca.key" -sha256 -days 3650 -set_serial "$(serial)" \
            -subj "/O=lfd/CN=lfd deployment CA $(date -u +%Y-%m-%d) $(od -An -tx1 -N4 /dev/urandom | tr -d ' \n')" -out "$work/ca.crt"
        chmod 600 "$work/ca.key" "$work/ca.crt"
        mv -f "$work/ca.key" "$out/ca.key"
        mv -f "$work/ca.crt" "$out/ca.crt"
        echo "make-credentials.sh: made a new deployment CA $out/ca.crt (every certificate is made again)"
    else
        { [ -f "$out/ca.crt" ] && [ -f "$out/ca.key" ]; } ||
            die "$out has only one of ca.crt and ca.key: restore the other, or --rotate to make a new CA (and every certificate)"
        same_key "$out/ca.crt" "$out/ca.key" ||
            die "$out/ca.crt is not the certificate of $out/ca.key: restore them, or --rotate"
        openssl x509 -in "$out/ca.crt" -noout -checkend "$month" >/dev/null ||
            die "the CA $out/ca.crt expires within 30 days: --rotate to make a new CA (and every certificate)"
    fi
    # current NAME: NAME.crt and NAME.key exist, match, are signed by the CA and are valid 30
    # days more.
    current() {
        local crt=$out/$1.crt key=$out/$1.key
        [ -f "$crt" ] && [ -f "$key" ] &&
            openssl verify -CAfile "$out/ca.crt" "$crt" >/dev/null 2>&1 &&
            openssl x509 -in "$crt" -noout -checkend "$month" >/dev/null 2>&1 &&
            same_key "$crt" "$key"
    }
    # router_names_match: router.crt names exactly the addresses and names of $san.
    router_names_match() {
        local crt=$out/router.crt e have n=0
        have=$(openssl x509 -in "$crt" -noout -ext subjectAltName 2>/dev/null | sed -n '2,$p' | tr ',' '\n' | grep -c .) ||
            return 1
        IFS=, read -r -a want <<<"$san"
        for e in "${want[@]}"; do
            n=$((n + 1))
            case "$e" in
            IP:*) openssl x509 -in "$crt" -noout -checkip "${e#IP:}" | grep -q "does match" || return 1 ;;
            DNS:*) openssl x509 -in "$crt" -noout -checkhost "${e#DNS:}" | grep -q "does match" || return 1 ;;
            esac
        done
        [ "$have" = "$n" ]
    }
    issue() { # issue NAME CN EXTENSIONS: NAME.key and NAME.crt (825 days) signed by the CA
        newkey "$work/$1.key"
        ossl "making $1's certificate request" req -new -config "$work/openssl.cnf" \
            -key "$work/$1.key" -subj "/O=lfd/CN=$2" -out "$work/$1.csr"
        ossl "signing $1's certificate" x509 -req -in "$work/$1.csr" -CA "$out/ca.crt" \
            -CAkey "$out/ca.key" -set_serial "$(serial)" -days 825 -sha256 \
            -extfile "$work/openssl.cnf" -extensions "$3" -out "$work/$1.crt"
        chmod 600 "$work/$1.key" "$work/$1.crt"
        mv -f "$work/$1.key" "$out/$1.key"
        mv -f "$work/$1.crt" "$out/$1.crt"
        made+=("$1")
    }
    made=()
    if ! current router || ! router_names_match; then
        issue router "lfd router" server
    fi
    for r in "${ROLES[@]}"; do
        current "$r" || issue "$r" "$r" client
    done
    [ ${#made[@]} = 0 ] || echo "make-credentials.sh: made a new certificate and key for: ${made[*]} (the router's names: $san)"
fi

P=$prefix
# The TLS settings of the router and of a role (`client_tls ROLE`), empty without TLS.
router_tls=
if [ "$tls" = 1 ]; then
    router_tls="    // TLS with mutual authentication: the router shows router.crt, and accepts only peers
    // with a certificate signed by the deployment CA.
    link: {
      tx: { lease: 1000, keep_alive: 4 },
      tls: {
        root_ca_certificate: \"$at/ca.crt\",
        listen_certificate: \"$at/router.crt\",
        listen_private_key: \"$at/router.key\",
        enable_mtls: true,
      },
    },"
fi
client_tls() {
    [ "$tls" = 1 ] || return 0
    cat <<EOF
    // TLS with mutual authentication: the router must show a certificate of the deployment
    // CA naming the address connected to; this session shows the role's certificate.
    link: {
      tx: { lease: 1000, keep_alive: 4 },
      tls: {
        root_ca_certificate: "$at/ca.crt",
        connect_certificate: "$at/$1.crt",
        connect_private_key: "$at/$1.key",
        enable_mtls: true,
        verify_name_on_connect: true,
      },
    },
EOF
}
plain_link='    link: { tx: { lease: 1000, keep_alive: 4 } },'
link_of() { # link_of ROLE|router: the transport/link section
    if [ "$tls" = 0 ]; then
        printf '%s' "$plain_link"
    elif [ "$1" = router ]; then
        printf '%s' "$router_tls"
    else
        client_tls "$1"
    fi
}
# A subject: the role's user and, with TLS, the role's certificate (its common name).
subject() {
    if [ "$tls" = 1 ]; then
        printf '      { id: "%s", usernames: ["%s"], cert_common_names: ["%s"] },\n' "$1" "$1" "$1"
    else
        printf '      { id: "%s", usernames: ["%s"] },\n' "$1" "$1"
    fi
}
# The health and liveliness rules of every role with service names; `own ROLE`: their ids, as
# `, "a", "b"` to append to the role's rule list.
service_rules() {
    local r n keys
    for r in "${ROLES[@]}"; do
        [ -n "${names[$r]}" ] || continue
        keys=""
        for n in ${names[$r]}; do keys+="${keys:+, }\"$P/health/$n\""; done
        printf '      { id: "%s-health", permission: "allow", flows: ["ingress"],\n' "$r"
        printf '        messages: ["put"], key_exprs: [%s] },\n' "$keys"
        keys=""
        for n in ${names[$r]}; do keys+="${keys:+, }\"$P/alive/$n\""; done
        printf '      { id: "%s-alive", permission: "allow", flows: ["ingress"],\n' "$r"
        printf '        messages: ["liveliness_token"], key_exprs: [%s] },\n' "$keys"
    done
}
own() {
    [ -n "${names[$1]}" ] && printf ', "%s-health", "%s-alive"' "$1" "$1"
    return 0
}
write "$out/router.json5" <<EOF
// lfd's secure router profile, written by deploy/make-credentials.sh (key prefix "$P").
// Start it with: lfd router --zenoh-config $at/router.json5
// Every session must authenticate with a user of $at/dictionary.txt; the access-control
// rules below then decide, per user, what the router accepts from it (ingress) and passes to it
// (egress). Anything no rule allows is denied, whatever its key (default_permission "deny").
{
  mode: "router",
  listen: { endpoints: ["$router"] },
  scouting: { multicast: { enabled: false } },
  transport: {
$(link_of router)
    auth: { usrpwd: { dictionary_file: "$at/dictionary.txt" } },
  },
  access_control: {
    enabled: true,
    default_permission: "deny",
    rules: [
      // Everything the router routes may be delivered to any authenticated role.
      { id: "receive", permission: "allow", flows: ["egress"],
        messages: ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                   "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
        key_exprs: ["**"] },
      // Any role may subscribe to anything and look at the liveliness tokens.
      { id: "observe", permission: "allow", flows: ["ingress"],
        messages: ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
        key_exprs: ["**"] },
      // Each role's services publish their health and hold their liveliness tokens, under
      // their own names only (--names).
$(service_rules)
      // The robot (lfd-sim or a driver): the only publisher of robot/state, the simulator's
      // topics and its episode-control queryable.
      { id: "robot-publish", permission: "allow", flows: ["ingress"],
        messages: ["put"], key_exprs: ["$P/robot/state", "$P/sim/**", "$P/camera/**"] },
      { id: "robot-serve", permission: "allow", flows: ["ingress"],
        messages: ["declare_queryable", "reply"], key_exprs: ["$P/sim/episode/control"] },
      // The controller (lfd-expert, lfd-policy): the only publisher of robot/command.
      { id: "controller-publish", permission: "allow", flows: ["ingress"],
        messages: ["put"], key_exprs: ["$P/robot/command", "$P/policy/**"] },
      { id: "controller-serve", permission: "allow", flows: ["ingress"],
        messages: ["declare_queryable", "reply"], key_exprs: ["$P/policy/control"] },
      { id: "controller-query", permission: "allow", flows: ["ingress"],
        messages: ["query"], key_exprs: ["$P/sim/episode/control"] },
      { id: "vision-publish", permission: "allow", flows: ["ingress"],
        messages: ["put"], key_exprs: ["$P/vision/**", "$P/camera/**"] },
      { id: "learner-publish", permission: "allow", flows: ["ingress"],
        messages: ["put"], key_exprs: ["$P/learner/**"] },
      // The supervisor (lfd run) drives the episodes and the policy server.
      { id: "supervisor-query", permission: "allow", flows: ["ingress"],
        messages: ["query"], key_exprs: ["$P/sim/episode/control", "$P/policy/control"] },
    ],
    subjects: [
$(for r in "${ROLES[@]}"; do subject "$r"; done)
    ],
    policies: [
      { id: "every-role", rules: ["receive", "observe"],
        subjects: [$(printf '"%s", ' "${ROLES[@]}" | sed 's/, $//')] },
      { id: "robot", rules: ["robot-publish", "robot-serve"$(own robot)], subjects: ["robot"] },
      { id: "controller", rules: ["controller-publish", "controller-serve", "controller-query"$(own controller)],
        subjects: ["controller"] },
      { id: "vision", rules: ["vision-publish"$(own vision)], subjects: ["vision"] },
      { id: "learner", rules: ["learner-publish"$(own learner)], subjects: ["learner"] },
      { id: "supervisor", rules: ["supervisor-query"$(own supervisor)], subjects: ["supervisor"] },
      // tools (recorders, lfd topic): read-only, but for the health and liveliness of its
      // services (lfd-recorder).
$( [ -n "${names[tools]}" ] && printf '      { id: "tools", rules: [%s], subjects: ["tools"] },\n' "$(own tools | sed 's/^, //')")
    ],
  },
}
EOF

for r in "${ROLES[@]}"; do
    write "$out/$r.json5" <<EOF
// lfd's secure client profile for the role "$r", written by deploy/make-credentials.sh.
// Use it with: --zenoh-config $at/$r.json5 (any lfd service or command).
{
  mode: "client",
  connect: {
    endpoints: ["$router"],
    timeout_ms: $timeout_ms,
    exit_on_failure: true,
    retry: { period_init_ms: 250, period_max_ms: 1000, period_increase_factor: 2 },
  },
  scouting: { multicast: { enabled: false } },
  transport: {
$(link_of "$r")
    auth: { usrpwd: { user: "$r", password: "${pass[$r]}" } },
  },
}
EOF
done

echo "make-credentials.sh: wrote $out/{dictionary.txt,router.json5,$(printf '%s.json5,' "${ROLES[@]}" | sed 's/,$//')} (key prefix $P, router $router)"
if [ "$tls" = 1 ]; then
    echo "make-credentials.sh: TLS with mutual authentication: $out/{ca.crt,router.crt,router.key,ROLE.crt,ROLE.key}; keep ca.key on this machine only"
else
    echo "make-credentials.sh: warning: $router is not TLS: passwords and messages cross the network unencrypted (give --router tls/HOST:PORT)" >&2
fi
