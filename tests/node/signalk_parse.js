// Signal K's NMEA 0183 parser (@signalk/nmea0183-signalk, the one inside signalk-server) over
// the lines on stdin: one JSON line out per line in, {"delta": …} or {"delta": null} or
// {"error": "…"}.  argv[2] is the node_modules directory that holds the parser.
'use strict'
const path = require('path')
const readline = require('readline')

const Parser = require(path.join(process.argv[2], '@signalk', 'nmea0183-signalk'))
const parser = new Parser()
const lines = readline.createInterface({ input: process.stdin, crlfDelay: Infinity })

lines.on('line', (line) => {
  let out
  try {
    const delta = parser.parse(line)
    out = { delta: delta === undefined ? null : delta }
  } catch (err) {
    out = { error: String(err && err.message ? err.message : err) }
  }
  process.stdout.write(JSON.stringify(out) + '\n')
})
