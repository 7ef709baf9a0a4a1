# Shared steps of the shell scripts in scripts/ (sourced, not run):
#     source "$(dirname "$0")/lib/common.sh"
# help_if_asked "$@"   prints the script's leading comment block and exits on -h or --help.
# start_server DIR NAME BINARY [SERVE ARGS...]
#                      starts `BINARY serve --grpc 127.0.0.1:0 --http 127.0.0.1:0 ARGS...` in the
#                      background (stdout DIR/NAME.ready, stderr DIR/NAME.log), waits up to 30 s
#                      for its ready line and sets SERVER_PID, SERVER_GRPC and SERVER_HTTP
#                      (HOST:PORT) and SERVER_URL (http://GRPC). ARGS may set --grpc or --http
#                      instead (a later flag is refused, so give both or neither).

help_if_asked() {
    case "${1:-}" in
        -h | --help)
            awk 'NR == 1 { next } /^#/ { sub(/^# ?/, ""); print; next } { exit }' "$0"
            exit 0
            ;;
    esac
}

start_server() {
    local dir=$1 name=$2 binary=$3
    shift 3
    local listen=(--grpc 127.0.0.1:0 --http 127.0.0.1:0)
    case " $* " in *" --grpc "* | *" --http "*) listen=() ;; esac
    "$binary" serve "${listen[@]}" "$@" >"$dir/$name.ready" 2>"$dir/$name.log" &
    SERVER_PID=$!
    local _
    for _ in $(seq 300); do
        grep -q ready "$dir/$name.ready" 2>/dev/null && break
        if ! kill -0 "$SERVER_PID" 2>/dev/null; then
            echo "error: $binary serve $* exited: $(cat "$dir/$name.log")" >&2
            return 1
        fi
        sleep 0.1
    done
    if ! grep -q ready "$dir/$name.ready"; then
        echo "error: $binary serve $* did not become ready in 30 s" >&2
        return 1
    fi
    SERVER_GRPC=$(grep -o 'grpc=[^ ]*' "$dir/$name.ready" | cut -d= -f2)
    SERVER_HTTP=$(grep -o 'http=[^ ]*' "$dir/$name.ready" | cut -d= -f2)
    SERVER_URL="http://$SERVER_GRPC"
}
