#!/usr/bin/env bash
# A small network of "hosts" on this machine, for trying a multi-host run and its faults
# without other machines: each host is a network namespace with its own address on one
# switch (a bridge in a namespace of its own). Nothing listens outside the namespaces.
# Needs root (or CAP_SYS_ADMIN and CAP_NET_ADMIN) and iproute2's `ip` and `tc`.
#
#   deploy/multihost/sim.sh up NET HOST...       a switch and HOSTs (10.77.0.1, .2, ... in order)
#   deploy/multihost/sim.sh add NET HOST         one more host (the next free address)
#   deploy/multihost/sim.sh addr NET HOST        print HOST's address
#   deploy/multihost/sim.sh exec NET HOST CMD... run CMD on HOST (exec: its pid is CMD's)
#   deploy/multihost/sim.sh link NET HOST up|down   plug HOST's cable in, or pull it out
#   deploy/multihost/sim.sh shape NET HOST RATE  limit HOST's link to RATE (tc tbf, both ways,
#                                                e.g. 2mbit); RATE `off` lifts the limit
#   deploy/multihost/sim.sh del NET HOST         kill HOST's processes and remove it for good
#   deploy/multihost/sim.sh down NET             kill every process of NET and remove it
#
# Each host gives up on a TCP peer after ~13 s (net.ipv4.tcp_retries2=5, README.md §5);
# SIM_TCP_RETRIES2=15 keeps the kernel's default.
#
# Namespaces are named NET-HOST (NET-sw for the switch); HOST is at most 12 characters of
# [a-z0-9]. A multi-host run on it, as deploy/multihost/ documents (TLS, user/password):
# tests/tests/netns.rs.
set -euo pipefail

usage() { sed -n '2,20p' "$0" >&2; exit 2; }
[ $# -ge 2 ] || usage
cmd=$1 net=$2
shift 2
[[ $net =~ ^[a-z0-9]{1,20}$ ]] || { echo "sim.sh: NET '$net' must be 1-20 characters of [a-z0-9]" >&2; exit 2; }
sw="$net-sw"
subnet=10.77.0
# SIM_TCP_RETRIES2=15 (the kernel's default) shows what a run does without README.md §5's setting.
tcp_retries2=${SIM_TCP_RETRIES2:-5}
[[ $tcp_retries2 =~ ^[0-9]{1,2}$ ]] || { echo "sim.sh: SIM_TCP_RETRIES2 must be a small number" >&2; exit 2; }

check_host() {
  [[ $1 =~ ^[a-z0-9]{1,12}$ && $1 != sw ]] || {
    echo "sim.sh: HOST '$1' must be 1-12 characters of [a-z0-9], not 'sw'" >&2
    exit 2
  }
}
exists() { ip netns list | awk '{print $1}' | grep -qx "$1"; }
hosts() { ip netns list | awk '{print $1}' | sed -n "s/^$net-\(.*\)$/\1/p" | grep -vx sw || true; }
addr_of() { ip -n "$net-$1" -4 -o addr show dev eth0 | awk '{print $4}' | cut -d/ -f1; }

add_host() {
  local host=$1 n
  check_host "$host"
  exists "$sw" || { echo "sim.sh: no network '$net' (sim.sh up $net ...)" >&2; exit 1; }
  exists "$net-$host" && { echo "sim.sh: $host is already on $net" >&2; exit 1; }
  # The lowest free address, so a removed host's address can be reused.
  local used
  used=$(for h in $(hosts); do addr_of "$h"; done | awk -F. '{print $4}')
  for n in $(seq 1 250); do
    grep -qx "$n" <<<"$used" || break
  done
  ip netns add "$net-$host"
  ip -n "$net-$host" link set lo up
  # As README.md §5 recommends for every host of a run: a TCP connection whose peer is gone
  # is given up after ~13 s of unanswered retransmissions, not the kernel's ~15 min.
  ip netns exec "$net-$host" sysctl -qw "net.ipv4.tcp_retries2=$tcp_retries2"
  ip -n "$sw" link add "v-$host" type veth peer name eth0 netns "$net-$host"
  ip -n "$sw" link set "v-$host" master br0 up
  ip -n "$net-$host" addr add "$subnet.$n/24" dev eth0
  ip -n "$net-$host" link set eth0 up
}

kill_ns() { # every process in namespace $1, with SIGKILL
  local pids
  pids=$(ip netns pids "$1" 2>/dev/null || true)
  [ -z "$pids" ] || kill -9 $pids 2>/dev/null || true
}

case "$cmd" in
  up)
    [ $# -ge 1 ] || usage
    exists "$sw" && { echo "sim.sh: network '$net' exists (sim.sh down $net first)" >&2; exit 1; }
    ip netns add "$sw"
    ip -n "$sw" link add br0 type bridge
    ip -n "$sw" link set br0 up
    for h in "$@"; do add_host "$h"; done
    for h in "$@"; do echo "$h $(addr_of "$h")"; done
    ;;
  add)
    [ $# -eq 1 ] || usage
    add_host "$1"
    addr_of "$1"
    ;;
  addr)
    [ $# -eq 1 ] || usage
    check_host "$1"
    addr_of "$1"
    ;;
  exec)
    [ $# -ge 2 ] || usage
    check_host "$1"
    host=$1
    shift
    exec ip netns exec "$net-$host" "$@"
    ;;
  link)
    [ $# -eq 2 ] && [[ $2 == up || $2 == down ]] || usage
    check_host "$1"
    # The switch's side: the host sees its carrier go, as when a cable is pulled.
    ip -n "$sw" link set "v-$1" "$2"
    ;;
  shape)
    [ $# -eq 2 ] || usage
    check_host "$1"
    host=$1 rate=$2
    for side in "$net-$host eth0" "$sw v-$host"; do
      read -r ns dev <<<"$side"
      ip netns exec "$ns" tc qdisc del dev "$dev" root 2>/dev/null || true
      if [ "$rate" != off ]; then
        # A token bucket: RATE on average, bursts of 32 kbit, packets queued at most 400 ms.
        ip netns exec "$ns" tc qdisc add dev "$dev" root tbf rate "$rate" burst 32kbit latency 400ms
      fi
    done
    ;;
  del)
    [ $# -eq 1 ] || usage
    check_host "$1"
    kill_ns "$net-$1"
    ip netns del "$net-$1" 2>/dev/null || true
    ;;
  down)
    for h in $(hosts); do
      kill_ns "$net-$h"
      ip netns del "$net-$h" 2>/dev/null || true
    done
    if exists "$sw"; then ip netns del "$sw"; fi
    ;;
  *) usage ;;
esac
