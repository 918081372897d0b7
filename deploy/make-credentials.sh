#!/usr/bin/env bash
# Makes the secure zenoh profile of an lfd deployment: user/password credentials for each role
# and a router configuration that authenticates every session and enforces access-control
# rules (deploy/DEPLOY.md, "Authentication and access control").
#
#   deploy/make-credentials.sh [--key-prefix P] [--router ENDPOINT] [--connect-timeout-ms N]
#                              [--names ROLE=NAME[,NAME...]]... [--rotate] OUT_DIR
#
# Writes into OUT_DIR (created with mode 0700; every file mode 0600):
#   dictionary.txt      user:password, one line per role (read by the router only)
#   router.json5        `lfd router --zenoh-config`: listens on ENDPOINT, checks the dictionary,
#                       access control with default_permission "deny"
#   ROLE.json5          a client configuration per role (robot, controller, vision, learner,
#                       supervisor, tools): connects to ENDPOINT with the role's user/password
#
# Each role may publish `health/NAME` and hold the liveliness token `alive/NAME` only for its
# own services' names (their --name): robot=sim, controller=expert,policy, vision=vision,
# learner=learner, tools=recorder, supervisor none. --names ROLE=NAME,... replaces a role's
# list (e.g. --names robot=panda for a driver named `panda`; --names supervisor= for none).
#
# Idempotent: an existing dictionary.txt keeps its passwords (missing roles are added); the
# .json5 files are written again from it (so a new --key-prefix or --router takes effect).
# --rotate draws new passwords for every role. Passwords: 24 random bytes from /dev/urandom, hex.
set -euo pipefail

ROLES=(robot controller vision learner supervisor tools)
prefix=lfd
router=tcp/127.0.0.1:7447
timeout_ms=30000
rotate=0
out=
# role -> the names of its services (space-separated).
declare -A names=([robot]="sim" [controller]="expert policy" [vision]="vision"
    [learner]="learner" [supervisor]="" [tools]="recorder")

usage() {
    sed -n '2,20p' "$0" | sed 's/^# \{0,1\}//'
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
[ -n "$prefix" ] && [ "${prefix: -1}" != / ] || die "--key-prefix '$prefix': give one or more /-separated names"
for p in "${parts[@]}"; do
    [[ "$p" =~ ^[A-Za-z0-9_.-]{1,64}$ ]] ||
        die "--key-prefix '$prefix': part '$p' must have 1 to 64 letters, digits, '_', '-' or '.'"
done
[[ "$router" =~ ^(tcp|unixsock-stream)/[^\"\\[:space:]]+$ ]] ||
    die "--router '$router': give a zenoh endpoint such as tcp/10.0.0.1:7447"
[[ "$timeout_ms" =~ ^[0-9]+$ ]] || die "--connect-timeout-ms '$timeout_ms': give milliseconds"

umask 077
mkdir -p "$out"
chmod 700 "$out"
out=$(cd "$out" && pwd)
dict=$out/dictionary.txt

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
        [ "$user" != "$line" ] && [ -n "$user" ] && [ -n "${line#*:}" ] ||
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

P=$prefix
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
// Start it with: lfd router --zenoh-config $out/router.json5
// Every session must authenticate with a user of $dict; the access-control
// rules below then decide, per user, what the router accepts from it (ingress) and passes to it
// (egress). Anything no rule allows is denied, whatever its key (default_permission "deny").
{
  mode: "router",
  listen: { endpoints: ["$router"] },
  scouting: { multicast: { enabled: false } },
  transport: {
    link: { tx: { lease: 1000, keep_alive: 4 } },
    auth: { usrpwd: { dictionary_file: "$dict" } },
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
$(for r in "${ROLES[@]}"; do printf '      { id: "%s", usernames: ["%s"] },\n' "$r" "$r"; done)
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
// Use it with: --zenoh-config $out/$r.json5 (any lfd service or command).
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
    link: { tx: { lease: 1000, keep_alive: 4 } },
    auth: { usrpwd: { user: "$r", password: "${pass[$r]}" } },
  },
}
EOF
done

echo "make-credentials.sh: wrote $out/{dictionary.txt,router.json5,$(printf '%s.json5,' "${ROLES[@]}" | sed 's/,$//')} (key prefix $P, router $router)"
