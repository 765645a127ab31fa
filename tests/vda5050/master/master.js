// A third-party VDA 5050 master for the refcart tests: vda-5050-lib's MasterController, driven by JSON
// commands on stdin (one per line) and reporting every callback as one JSON line on stdout.
//
//   node master.js mqtt://127.0.0.1:PORT [USERNAME PASSWORD]
//   stdin:  {"op": "order", "serial": "cart1", "order": {...headerless order...}}
//           {"op": "instant", "serial": "cart1", "actions": [{"actionId", "actionType", "blockingType"}]}
//           {"op": "quit"}
//   stdout: {"ev": "started"} first, then {"ev": ..., "serial": ..., "t": UNIX seconds, ...}
"use strict";
const readline = require("readline");
const { MasterController } = require("vda-5050-lib");

const [brokerUrl, username, password] = process.argv.slice(2);
const now = () => Date.now() / 1000;
const emit = (ev) => process.stdout.write(JSON.stringify({ t: now(), ...ev }) + "\n");
const agv = (serial) => ({ manufacturer: "refcart", serialNumber: serial });
const errorOf = (e) => (e ? { errorType: e.errorType, errorLevel: e.errorLevel,
                              errorDescription: e.errorDescription } : null);

const transport = { brokerUrl, heartbeat: 10, reconnectPeriod: 1000 };
if (username) { transport.username = username; transport.password = password; }
const mc = new MasterController({ interfaceName: "uagv", transport, vdaVersion: "2.0.0" }, {});

function order(serial, o) {
  const handler = {
    onOrderProcessed: (withError, byCancelation, active, ctx) => emit({ ev: "orderProcessed", serial,
      orderId: ctx.order.orderId, orderUpdateId: ctx.order.orderUpdateId, error: errorOf(withError),
      byCancelation, active, lastNodeId: ctx.state.lastNodeId }),
    onNodeTraversed: (node, nextEdge, nextNode, ctx) => emit({ ev: "nodeTraversed", serial,
      orderId: ctx.order.orderId, orderUpdateId: ctx.order.orderUpdateId, nodeId: node.nodeId,
      sequenceId: node.sequenceId }),
    onEdgeTraversing: (edge, start, end, changes, count, ctx) => emit({ ev: "edgeTraversing", serial,
      orderId: ctx.order.orderId, edgeId: edge.edgeId, changes, count }),
    onEdgeTraversed: (edge, start, end, ctx) => emit({ ev: "edgeTraversed", serial,
      orderId: ctx.order.orderId, edgeId: edge.edgeId }),
    onActionStateChanged: (as, withError, action) => emit({ ev: "orderActionState", serial,
      actionId: as.actionId, status: as.actionStatus, error: errorOf(withError) }),
  };
  mc.assignOrder(agv(serial), o, handler).then(
    (sent) => emit({ ev: sent ? "orderSent" : "orderDiscarded", serial, orderId: o.orderId,
                     orderUpdateId: o.orderUpdateId }),
    (err) => emit({ ev: "orderRejected", serial, orderId: o.orderId, reason: String(err && err.message) }));
}

// vda-5050-lib 1.4.0 deviates from VDA 5050 2.0.0 here: its 2.0.0 InstantActions carry the actions in
// `instantActions` (the 1.1 name; its validator requires it) instead of `actions`. A conforming vehicle
// refuses that; so this master sends both fields (the library ignores `actions`, the vehicle reads it),
// unless the command says {"native": true}: then it sends what the library alone would.
function instant(serial, actions, native) {
  const body = native ? { instantActions: actions } : { actions, instantActions: actions };
  mc.initiateInstantActions(agv(serial), body, {
    onActionStateChanged: (as, withError, action) => emit({ ev: "actionState", serial, actionId: as.actionId,
      actionType: action.actionType, status: as.actionStatus, error: errorOf(withError) }),
    onActionError: (error, action) => emit({ ev: "actionError", serial, actionId: action.actionId,
      actionType: action.actionType, error: errorOf(error) }),
  }).then(() => emit({ ev: "instantSent", serial, actionIds: actions.map((a) => a.actionId) }),
          (err) => emit({ ev: "instantRejected", serial, reason: String(err && err.message) }));
}

mc.start().then(() => {
  emit({ ev: "started" });
  const rl = readline.createInterface({ input: process.stdin });
  rl.on("line", (line) => {
    let cmd;
    try { cmd = JSON.parse(line); } catch (e) { emit({ ev: "badCommand", line }); return; }
    if (cmd.op === "order") order(cmd.serial, cmd.order);
    else if (cmd.op === "instant") instant(cmd.serial, cmd.actions, cmd.native === true);
    else if (cmd.op === "quit") mc.stop().then(() => process.exit(0));
  });
  rl.on("close", () => mc.stop().then(() => process.exit(0)));
}, (err) => { emit({ ev: "startFailed", reason: String(err && err.message) }); process.exit(2); });
