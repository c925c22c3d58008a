"""``hil spy`` without a display, for bench/bench_hil.py: every channel of an LCM log
decoded with the project's Java types through lcm-spy's own type lookup, as lcm-spy's
channel table."""
from __future__ import annotations

import os
import subprocess
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


SPY_JAVA = r"""
import java.io.*;
import java.lang.reflect.*;
import java.util.*;
import lcm.logging.Log;
import lcm.spy.LCMTypeDatabase;

/** lcm-spy's channel table, headless: every event of a log looked up by its
 *  fingerprint in lcm-spy's type database (the jars on CLASSPATH) and decoded. */
public class SpyDecode {
    static class Chan { String type = "?"; long n, bad, bytes, first = -1, last; Object lastMsg; }

    static String show(Object v) throws Exception {
        if (v == null) return "null";
        Class<?> c = v.getClass();
        if (c.isArray()) {
            int n = Array.getLength(v);
            StringBuilder sb = new StringBuilder("[");
            for (int i = 0; i < Math.min(n, 4); i++) sb.append(i > 0 ? ", " : "").append(show(Array.get(v, i)));
            if (n > 4) sb.append(", ... (").append(n).append(")");
            return sb.append("]").toString();
        }
        if (v instanceof Double || v instanceof Float) return String.format("%.4g", ((Number) v).doubleValue());
        if (v instanceof String) return "\"" + v + "\"";
        return v.toString();
    }

    public static void main(String[] args) throws Exception {
        LCMTypeDatabase db = new LCMTypeDatabase();
        Log log = new Log(args[0], "r");
        TreeMap<String, Chan> chans = new TreeMap<>();
        while (true) {
            Log.Event ev;
            try { ev = log.readNext(); } catch (EOFException e) { break; }
            Chan ch = chans.computeIfAbsent(ev.channel, k -> new Chan());
            ch.n++; ch.bytes += ev.data.length;
            if (ch.first < 0) ch.first = ev.utime;
            ch.last = ev.utime;
            Class<?> cls = null;
            if (ev.data.length >= 8) {
                long fp = new DataInputStream(new ByteArrayInputStream(ev.data)).readLong();
                cls = db.getClassByFingerprint(fp);
            }
            if (cls == null) { ch.bad++; continue; }
            try {
                ch.lastMsg = cls.getConstructor(byte[].class).newInstance((Object) ev.data);
                ch.type = cls.getName();
            } catch (Exception e) { ch.bad++; }
        }
        log.close();
        System.out.println(String.format("%-16s %-32s %8s %8s %10s %11s", "Channel", "Type",
                                         "NumMsgs", "Hz", "Bandwidth", "Undecodable"));
        for (Map.Entry<String, Chan> e : chans.entrySet()) {
            Chan c = e.getValue();
            double span = (c.last - c.first) / 1e6;
            double hz = c.n > 1 && span > 0 ? (c.n - 1) / span : 0.0;
            double kbs = span > 0 ? c.bytes / span / 1024.0 : 0.0;
            System.out.println(String.format("%-16s %-32s %8d %8.1f %7.1fKB/s %11d", e.getKey(), c.type,
                                             c.n, hz, kbs, c.bad));
        }
        for (Map.Entry<String, Chan> e : chans.entrySet()) {
            Object m = e.getValue().lastMsg;
            if (m == null) continue;
            StringBuilder sb = new StringBuilder("  " + e.getKey() + " last:");
            int k = 0;
            for (Field f : m.getClass().getFields()) {
                if (Modifier.isStatic(f.getModifiers())) continue;
                if (k++ >= 10) { sb.append(" ..."); break; }
                sb.append(" ").append(f.getName()).append("=").append(show(f.get(m)));
            }
            System.out.println(sb);
        }
    }
}
"""


def spy_decode(log: Path, cache_dir: str | None = None, timeout_s: float = 120.0) -> tuple[str, str]:
    """(command, output): the channel table of ``log`` decoded as lcm-spy does."""
    from lcmtypes.java_jar import build_jar
    from lcmtypes.tools import find_jar
    jar = build_jar(cache_dir)
    with tempfile.TemporaryDirectory(prefix="spydecode-") as tmp:
        src = Path(tmp) / "SpyDecode.java"
        src.write_text(SPY_JAVA)
        jars = [find_jar("lcm.jar")]        # lcm.spy.LCMTypeDatabase; our types after it
        cp = os.pathsep.join([*jars, str(jar)])
        cmd = ["java", "-Djava.awt.headless=true", "-cp", cp, str(src), str(log)]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s,
                           env=dict(os.environ, CLASSPATH=str(jar)))   # as hil spy sets it
        if r.returncode != 0:
            raise RuntimeError(f"java SpyDecode failed ({r.returncode}): {r.stderr.strip()}")
        # lcm-spy's class scan names every GUI class it cannot load without the chart
        # jars (harmless, lcm-spy prints the same): counted, not shown
        lines, noise = [], 0
        for ln in r.stdout.splitlines():
            if ln.startswith("ClassDiscoverer:"):
                noise += 1
            elif not (ln.startswith(" ") and ln.strip().split(":")[0] in ("jar", "class")):
                lines.append(ln)
        if noise:
            lines.insert(0, f"(lcm-spy's class scan skipped {noise} GUI classes of lcm.jar)")
        shown = " ".join(["java", "-Djava.awt.headless=true", "-cp",
                          ":".join([*(Path(j).name for j in jars), jar.name]),
                          "SpyDecode.java", str(log)])
        return f"CLASSPATH={jar} {shown}", "\n".join(lines) + "\n"
