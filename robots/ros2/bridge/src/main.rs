// Minimal zenoh-bridge-ros2dds, in the shape of upstream's
// zenoh-bridge-ros2dds/src/main.rs (EPL-2.0 OR Apache-2.0, ZettaScale), built
// from crates.io because the bridge binary crate itself is not published.
// Flags: -c CONFIG.json5, -l/-e ENDPOINT (repeatable), -m peer|client|router,
// -d/--domain ID. The ros2dds plugin reads ROS_DOMAIN_ID, ROS_LOCALHOST_ONLY
// and ROS_AUTOMATIC_DISCOVERY_RANGE from the environment itself.
use zenoh::config::Config;
use zenoh::internal::{plugins::PluginsManager, runtime::RuntimeBuilder};
use zenoh_plugin_trait::Plugin;

fn parse_args() -> Config {
    let mut args = std::env::args().skip(1);
    let (mut config, mut listen, mut connect, mut mode) = (None, vec![], vec![], None);
    let mut domain = None;
    while let Some(flag) = args.next() {
        let mut value = || args.next().unwrap_or_else(|| panic!("{flag} needs a value"));
        match flag.as_str() {
            "-c" | "--config" => config = Some(Config::from_file(value()).expect("bad config")),
            "-l" | "--listen" => listen.push(value()),
            "-e" | "--connect" => connect.push(value()),
            "-m" | "--mode" => mode = Some(value()),
            "-d" | "--domain" => domain = Some(value().parse::<u32>().expect("bad domain")),
            "-V" | "--version" => {
                println!("zenoh-bridge-ros2dds {}", zenoh_plugin_ros2dds::ROS2Plugin::PLUGIN_LONG_VERSION);
                std::process::exit(0);
            }
            _ => {
                eprintln!("usage: zenoh-bridge-ros2dds [-c CONFIG] [-l ENDPOINT].. [-e ENDPOINT].. [-m peer|client|router] [-d DOMAIN]");
                std::process::exit(if flag == "-h" || flag == "--help" { 0 } else { 2 });
            }
        }
    }
    let mut config = config.unwrap_or_default();
    let mut set = |key: &str, json: String| config.insert_json5(key, &json).unwrap_or_else(|e| panic!("{key}: {e}"));
    // Like upstream: the command line overrides the file; router is the default mode.
    if let Some(m) = mode {
        set("mode", format!("{m:?}"));
    }
    if !listen.is_empty() {
        set("listen/endpoints", format!("{listen:?}"));
    }
    if !connect.is_empty() {
        set("connect/endpoints", format!("{connect:?}"));
    }
    if let Some(d) = domain {
        set("plugins/ros2dds/domain", d.to_string());
    }
    // Timestamps are needed by the PublicationCache behind TRANSIENT_LOCAL topics.
    set("timestamping/enabled", "true".into());
    set("adminspace/enabled", "true".into());
    if config.get_json("mode").map_or(true, |m| m == "null") {
        config.insert_json5("mode", "\"router\"").unwrap();
    }
    // The plugin refuses to start without a (possibly empty) config section.
    if config.get_json("plugins/ros2dds").is_err() {
        config.insert_json5("plugins/ros2dds", "{}").unwrap();
    }
    config
}

#[tokio::main]
async fn main() {
    zenoh::init_log_from_env_or("z=info");
    let config = parse_args();
    log_startup(&config);
    // The plugin is linked statically: no dynamic plugin loading at all.
    let mut plugins_mgr = PluginsManager::static_plugins_only();
    plugins_mgr.declare_static_plugin::<zenoh_plugin_ros2dds::ROS2Plugin, &str>("ros2dds", true);
    let mut runtime = match RuntimeBuilder::new(config).plugins_manager(plugins_mgr).build().await {
        Ok(runtime) => runtime,
        Err(e) => {
            eprintln!("{e}. Exiting...");
            std::process::exit(255);
        }
    };
    if let Err(e) = runtime.start().await {
        eprintln!("Failed to start Zenoh runtime: {e}. Exiting...");
        std::process::exit(255);
    }
    futures::future::pending::<()>().await;
}

fn log_startup(config: &Config) {
    eprintln!(
        "zenoh-bridge-ros2dds {} mode={} listen={} connect={}",
        zenoh_plugin_ros2dds::ROS2Plugin::PLUGIN_LONG_VERSION,
        config.get_json("mode").unwrap_or_default(),
        config.get_json("listen/endpoints").unwrap_or_default(),
        config.get_json("connect/endpoints").unwrap_or_default(),
    );
}
